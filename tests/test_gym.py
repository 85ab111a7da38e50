"""The Gymnasium environment: Gymnasium's own checker, seeding, the reward's definition and
the paper's law as a policy against the simulator."""

import dataclasses

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from usbl_homing.gym import ENV_ID, HomingEnv, LawPolicy  # noqa: E402
from usbl_homing.engine.runner import simulate  # noqa: E402
from usbl_homing.scenario import load_scenario  # noqa: E402


def paper1_sampled_saturated():
    """paper-1 at 10 Hz with the vehicle's actuator limits (the env's action box)."""
    sc = load_scenario("paper-1")
    sc = dataclasses.replace(sc, mode="sampled", control_period=0.1,
                             realism=dataclasses.replace(sc.realism, saturation=True))
    return dataclasses.replace(sc, log_every=sc.control_steps)


def rollout(env, actions=None, seed=0, policy=None, n=None):
    obs, info = env.reset(seed=seed)
    if policy is not None:
        policy.reset()
    out = [(obs, 0.0, info)]
    k = 0
    while n is None or k < n:
        a = policy(obs) if policy is not None else actions[k]
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, info))
        k += 1
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("name", ["monte-carlo", "paper-2-known"])
def test_gymnasiums_checker_passes(name):
    kw = {} if name == "monte-carlo" else {"control_period_s": 0.1}
    env = gymnasium.make(ENV_ID, scenario=name, **kw)
    check_env(env.unwrapped, skip_render_check=True)
    assert ("current_ned_mps" in env.observation_space.spaces) == (name == "paper-2-known")


def test_same_seed_same_episode_and_the_simulators_draws():
    env = HomingEnv("monte-carlo")  # paper-3's noise and a drawn start, attitude, current
    actions = np.random.default_rng(1).uniform(-1, 1, (40, 4))
    a, b = rollout(env, actions, seed=7, n=40), rollout(env, actions, seed=7, n=40)
    c = rollout(env, actions, seed=8, n=40)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b):
        assert ra == rb
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key])
        np.testing.assert_array_equal(ia["state"], ib["state"])
    assert not np.array_equal(a[0][2]["state"], c[0][2]["state"])
    # The episode's start is what simulate(sc, seed) draws for the same seed.
    traj = simulate(load_scenario("monte-carlo"), seed=7, log_every=10 ** 9)
    np.testing.assert_array_equal(a[0][2]["state"][0:3], traj.columns("x", "y", "z")[0])
    assert a[0][2]["drawn"].keys() == traj.drawn.keys()


def test_the_reward_is_the_documented_sum():
    """With only the progress weight the return is the true range's decrease (telescoping);
    with only the effort weight it is -w Σ|a|² T."""
    actions = np.random.default_rng(2).uniform(-1, 1, (30, 4))
    env = HomingEnv("paper-3", w_progress=1.0, w_effort=0.0, w_arrival=0.0)
    out = rollout(env, actions, seed=3, n=30)
    ret = sum(r for _, r, _ in out)
    assert ret == pytest.approx(out[0][2]["true_range_m"] - out[-1][2]["true_range_m"],
                                abs=1e-9)
    env = HomingEnv("paper-3", w_progress=0.0, w_effort=0.5, w_arrival=0.0)
    out = rollout(env, actions, seed=3, n=30)
    assert sum(r for _, r, _ in out) == pytest.approx(-0.5 * 0.1 * (actions ** 2).sum())


def test_bad_actions_and_settings_are_refused():
    env = HomingEnv("paper-3")
    env.reset(seed=0)
    for bad in ([1.5, 0, 0, 0], [np.nan, 0, 0, 0], [0, 0, 0]):
        with pytest.raises(ValueError, match="^action:"):
            env.step(bad)
    with pytest.raises(ValueError, match="^scenario: simulation.mode"):
        HomingEnv("paper-1")
    with pytest.raises(ValueError, match="^control_period_s:"):
        HomingEnv("paper-1", control_period_s=0.015)


def test_the_laws_policy_arrives_in_paper1_with_the_simulators_trajectory():
    """The paper's law as a policy in the env (paper-1 at 10 Hz, within the vehicle's
    actuator limits) arrives, and every control instant's plant state equals the
    simulator's sampled run of the same scenario (to 1e-9 of each quantity's scale)."""
    sc = paper1_sampled_saturated()
    traj = simulate(sc)
    env = HomingEnv(sc)
    out = rollout(env, seed=0, policy=LawPolicy(env))
    assert out[-1][2]["status"] == "arrived" == traj.status_name
    states = np.array([info["state"] for _, _, info in out])
    names = ("x", "y", "z", "qw", "qx", "qy", "qz", "ur", "vr", "wr", "p", "q", "r")
    sim = traj.columns(*names)
    assert states.shape == sim.shape  # one row per control instant, to the same end
    scale = np.maximum(np.abs(sim).max(axis=0), 1.0)
    assert (np.abs(states - sim) / scale).max() < 1e-9
    assert out[-1][2]["t"] == pytest.approx(traj["t"][-1])
    assert sum(r for _, r, _ in out) > 100.0  # the baseline's return: ~ 830 m of progress


def test_make_by_module_path_registers_the_env():
    """gymnasium.make("usbl_homing.gym:usbl-homing/Homing-v0") imports the module itself."""
    env = gymnasium.make("usbl_homing.gym:" + ENV_ID, scenario="paper-3")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and obs["usbl_fix_fresh"] == 1


def test_a_non_finite_or_out_of_bounds_state_ends_the_episode_as_diverged():
    env = HomingEnv("paper-3")
    env.reset(seed=0)
    env.x[10] = np.nan  # the plant blew up (white box)
    obs, reward, terminated, truncated, info = env.step(np.zeros(4))
    assert terminated and not truncated and info["status"] == "diverged"
    assert env.observation_space.contains(obs) and reward == -100.0
    env.reset(seed=0)
    env.x[12] = 50.0  # yaw rate beyond the observation's ±10 rad/s
    obs, reward, terminated, _, info = env.step(np.zeros(4))
    assert terminated and info["status"] == "diverged" and env.observation_space.contains(obs)


def test_the_laws_policy_follows_the_simulator_under_a_varying_known_current():
    """paper-2-known with a cubic series current (it varies, so the law needs its rates): the
    env observes the current with its first two rates, and the policy's run is the
    simulator's (first 60 s, 10 Hz, actuator limits)."""
    import tomllib

    from usbl_homing.scenario import preset_text

    text = preset_text("paper-2-known").replace(
        "velocity_ned_mps = [0.0, -1.0, 0.0]   # constant in NED (Section V)",
        'model = "series"\ninterpolation = "cubic"\ntimes_s = [0.0, 20.0, 45.0, 70.0]\n'
        "velocities_ned_mps = [[0.3, -1.1, 0.0], [0.45, -0.9, 0.1], [0.6, -0.6, 0.05], "
        "[0.6, -0.3, -0.1]]").replace('mode = "continuous"', 'mode = "sampled"').replace(
        "control_period_s = 0.01", "control_period_s = 0.1").replace(
        "t_max_s = 1500.0", "t_max_s = 60.0")
    sc = load_scenario(tomllib.loads(text))
    sc = dataclasses.replace(sc, log_every=sc.control_steps,
                             realism=dataclasses.replace(sc.realism, saturation=True))
    traj = simulate(sc)
    env = HomingEnv(sc)
    out = rollout(env, seed=0, policy=LawPolicy(env))
    assert np.abs(out[300][0]["current_rate_ned_mps2"]).max() > 1e-3  # it does vary
    states = np.array([info["state"] for _, _, info in out])
    sim = traj.columns("x", "y", "z", "qw", "qx", "qy", "qz", "ur", "vr", "wr", "p", "q", "r")
    assert states.shape == sim.shape == (601, 13)
    scale = np.maximum(np.abs(sim).max(axis=0), 1.0)
    assert (np.abs(states - sim) / scale).max() < 1e-9
