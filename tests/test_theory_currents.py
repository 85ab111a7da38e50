"""Section V against the code: the known-current law (Appendix E again), the observer's
linear error system (Theorem 2), paper-2 (Theorem 3), time-varying currents and conditions."""

import dataclasses
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from conftest import Z_COLUMNS, variant
from test_theory_no_current import appendix_e_solution
from usbl_homing.controller import CurrentObserver
from usbl_homing.control.observer import error_system_matrix, observer_derivative
from usbl_homing.rotations import quat_to_rotmat
from usbl_homing.engine.runner import loop_config, simulate
from usbl_homing.scenario import CurrentWarning, ScenarioError, load_scenario, preset_text
from usbl_homing.model.vehicle import plant_derivative


@pytest.fixture(scope="module")
def paper2():
    return simulate(load_scenario("paper-2"))


@pytest.fixture(scope="module")
def paper2_known():
    return simulate(load_scenario("paper-2-known"))


def observer_error_ned(traj):
    return np.column_stack([traj.columns("etil_n", "etil_e", "etil_d"),
                            traj.columns("vc_n", "vc_e", "vc_d")
                            - traj.columns("vc_hat_n", "vc_hat_e", "vc_hat_d")])


def test_known_current_follows_appendix_e(paper2_known):
    sc = load_scenario("paper-2-known")
    assert paper2_known.reached
    ref, Z = appendix_e_solution(paper2_known, sc.gains)
    assert np.max(np.abs(ref - Z)) <= 1e-6
    V2 = paper2_known["V2"]
    assert np.all(np.diff(V2) <= 1e-12 * V2[0])


def test_known_current_close_range_follows_appendix_e():
    sc = variant("close-range", current_mode="known", current_ned=np.array([0.3, -0.8, 0.1]),
                 current=dataclasses.replace(load_scenario("paper-2").current,
                                             mean_ned=np.array([0.3, -0.8, 0.1])))
    traj = simulate(sc)
    ref, Z = appendix_e_solution(traj, sc.gains)
    assert np.max(np.abs(ref - Z)) <= 1e-6


def check_theorem_2(traj, k_obs, tol=1e-6):
    """[R ẽ; R ṽ_c] = exp(A t) z_obs(0), A = [[-k_obs I, -I], [I, 0]]."""
    Zobs = observer_error_ned(traj)
    A = error_system_matrix(k_obs)
    # A written out from the proof of Theorem 2, independently of the helper:
    I3 = np.eye(3)
    assert np.array_equal(A, np.block([[-k_obs * I3, -I3], [I3, 0 * I3]]))
    exact = np.array([expm(A * t) @ Zobs[0] for t in traj["t"]])
    err = np.max(np.abs(exact - Zobs))
    assert err <= tol, err
    return Zobs


def test_observer_error_is_theorem_2_linear_system(paper2):
    Zobs = check_theorem_2(paper2, 10.0)
    # and it is GES: the current error has died out (paper Fig. 8)
    assert np.abs(Zobs[0, 4]) == pytest.approx(1.0)
    assert np.max(np.abs(Zobs[-1])) < 1e-12 + 1e-6


def test_observer_theorem_2_on_a_manoeuvre_with_large_rates():
    """The vehicle turns at up to ~40 deg/s under the law; the observer error is still
    exp(A t) z_obs(0) in NED."""
    sc = variant("close-range", current_mode="observer", k_obs=2.0,
                 current_ned=np.array([0.4, -0.6, 0.1]),
                 current=dataclasses.replace(load_scenario("paper-2").current,
                                             mean_ned=np.array([0.4, -0.6, 0.1])),
                 rate0_body=np.array([0.5, -0.4, 0.7]), t_max=60.0, log_every=1)
    traj = simulate(sc)
    assert np.max(np.abs(traj.columns("p", "q", "r"))) > np.deg2rad(30)
    check_theorem_2(traj, 2.0)


def test_observer_alone_whatever_the_vehicle_does():
    """The observer (25) driven by an open-loop tumbling vehicle (sinusoidal torques, no law),
    integrated with scipy: the NED error follows exp(A t) z_obs(0)."""
    sc = load_scenario("paper-2")
    veh = sc.vehicle.arrays()
    vc_ned = np.array([0.5, -1.0, 0.2])
    target = np.array([300.0, -200.0, 100.0])
    k_obs = 0.7

    def rhs(t, s):
        x, xo = s[:13], s[13:]
        tau = np.array([300.0, 2e3 * np.sin(0.5 * t), 8e3 * np.sin(0.3 * t + 1), 5e3 * np.cos(0.4 * t)])
        R = quat_to_rotmat(x[3:7] / np.linalg.norm(x[3:7]))
        e = R.T @ (target - x[0:3])
        return np.concatenate([plant_derivative(x, tau, veh, vc_ned),
                               observer_derivative(xo, e, x[7:10], x[10:13], k_obs)])

    x0 = np.zeros(13)
    x0[3] = 1.0
    x0[7:10] = [1.0, 0.0, 0.0]
    xo0 = np.concatenate([target - x0[0:3] + [3.0, -2.0, 1.0], [0.0, 0.0, 0.0]])
    t = np.linspace(0, 60, 301)
    sol = solve_ivp(rhs, (0, 60), np.concatenate([x0, xo0]), t_eval=t, method="DOP853",
                    rtol=1e-11, atol=1e-11)
    Zobs = []
    for k in range(t.size):
        x, xo = sol.y[:13, k], sol.y[13:, k]
        R = quat_to_rotmat(x[3:7] / np.linalg.norm(x[3:7]))
        e = R.T @ (target - x[0:3])
        Zobs.append(np.concatenate([R @ (e - xo[0:3]), vc_ned - R @ xo[3:6]]))
    Zobs = np.array(Zobs)
    rates = sol.y[10:13]
    assert np.max(np.abs(rates)) > np.deg2rad(20)
    A = error_system_matrix(k_obs)
    exact = np.array([expm(A * tk) @ Zobs[0] for tk in t])
    assert np.max(np.abs(exact - Zobs)) <= 1e-6


def test_current_observer_step_api_converges():
    """CurrentObserver.step in a user's 10 Hz loop estimates a constant current."""
    vc_ned = np.array([0.0, -1.0, 0.0])
    obs = CurrentObserver(k_obs=10.0)
    p = np.zeros(3)
    target = np.array([500.0, 500.0, 500.0])
    v_r = np.array([2.0, 0.0, 0.0])
    dt = 0.1
    for k in range(1500):
        psi = 0.05 * k * dt  # a slow constant turn: ω = [0, 0, 0.05]
        R = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        e = R.T @ (target - p)
        obs.step(e, v_r, np.array([0.0, 0.0, 0.05]), dt)
        # exact kinematics of this motion over dt (midpoint), plenty for a 1e-2 check
        psi_m = psi + 0.025 * dt
        Rm = np.array([[np.cos(psi_m), -np.sin(psi_m), 0], [np.sin(psi_m), np.cos(psi_m), 0],
                       [0, 0, 1]])
        p = p + dt * (Rm @ v_r + vc_ned)
    R = np.array([[np.cos(psi + 0.005), -np.sin(psi + 0.005), 0],
                  [np.sin(psi + 0.005), np.cos(psi + 0.005), 0], [0, 0, 1]])
    np.testing.assert_allclose(R @ obs.current_body, vc_ned, atol=2e-2)
    with pytest.raises(ValueError, match="k_obs"):
        CurrentObserver(k_obs=0.0)


def test_paper2_reaches_and_relative_sway_heave_converge(paper2):
    """Theorem 3: z -> 0 and the relative sway and heave velocities converge to zero."""
    assert paper2.reached
    sc = load_scenario("paper-2")
    assert paper2.stop_radius_m == pytest.approx(sc.vehicle.r_min(2.0, with_current=True))
    t = paper2["t"]
    late = t > 300.0  # the observer has converged (time constant 10 s), the turn is over
    for col in ("vr", "wr", "p", "q", "r"):
        assert np.max(np.abs(paper2[col][late])) < 1e-3 * np.max(np.abs(paper2[col]))
    assert abs(paper2["z1"][-1]) < 1e-6
    Z = paper2.columns(*Z_COLUMNS)
    assert np.max(np.abs(Z[-1, 2:])) < 1e-3
    # the velocity over ground points at the target at the end (x-axis does not: crab angle)
    p = paper2.columns("x", "y", "z")
    v_ground = (p[-1] - p[-2]) / (t[-1] - t[-2])
    to_target = np.array([500.0, 500.0, 500.0]) - p[-1]
    cosang = v_ground @ to_target / np.linalg.norm(v_ground) / np.linalg.norm(to_target)
    assert cosang > 0.999


def test_bad_initial_estimate_is_guarded_and_run_stays_finite():
    """v̂_c(0) = 3 m/s > V_d: the law uses the guarded estimate, nothing becomes NaN, and the
    observer pulls the estimate back so the vehicle still arrives."""
    sc = variant("paper-2", current_estimate0_body=np.array([3.0, 0.0, 0.0]))
    traj = simulate(sc)
    assert traj.reached and np.all(np.isfinite(traj.data))
    # the log carries the current the law used: the estimate scaled back onto 0.9 V_d
    used = traj.columns("vc_hat_n", "vc_hat_e", "vc_hat_d")
    assert np.linalg.norm(used[0]) == pytest.approx(0.9 * 2.0)
    assert traj["guarded"][0] == 1.0 and traj["guarded"][-1] == 0.0
    assert np.all(np.linalg.norm(used, axis=1) <= 0.9 * 2.0 + 1e-12)


def test_gauss_markov_current_is_seeded_and_has_its_statistics():
    text = preset_text("paper-2-known").replace(
        "velocity_ned_mps = [0.0, -1.0, 0.0]   # constant in NED (Section V)",
        'model = "gauss-markov"\nvelocity_ned_mps = [0.0, -0.5, 0.0]\ntime_constant_s = 50.0\n'
        "sigma_mps = 0.1\nsample_period_s = 5.0")
    import tomllib
    sc = load_scenario(tomllib.loads(text))
    t1 = sc.current.table(1e5, np.random.default_rng(1))
    t2 = sc.current.table(1e5, np.random.default_rng(1))
    t3 = sc.current.table(1e5, np.random.default_rng(2))
    assert np.array_equal(t1, t2) and not np.array_equal(t1, t3)
    x = t1[:, 1:4] - [0.0, -0.5, 0.0]
    n = x.shape[0]  # 20,002 samples, correlation time 10 samples: ~1000 independent ones
    assert np.all(np.abs(x.std(axis=0) - 0.1) < 0.015)
    lag1 = np.mean(x[1:] * x[:-1], axis=0) / x.var(axis=0)
    np.testing.assert_allclose(lag1, np.exp(-5.0 / 50.0), atol=0.03)
    assert n == int(np.ceil(1e5 / 5.0)) + 2
    # a run with it: different seeds, different trajectories; same seed, identical
    sc = dataclasses.replace(sc, t_max=100.0)
    a, b, c = simulate(sc, seed=1), simulate(sc, seed=1), simulate(sc, seed=2)
    assert np.array_equal(a.data, b.data) and not np.array_equal(a.data, c.data)


def test_series_current_is_interpolated_and_checked():
    base = preset_text("paper-2-known")
    series = ('model = "series"\ntimes_s = [0.0, 100.0, 200.0]\n'
              "velocities_ned_mps = [[0.0, -1.0, 0.0], [0.0, -0.5, 0.5], [0.3, 0.0, 0.0]]")
    text = base.replace("velocity_ned_mps = [0.0, -1.0, 0.0]   # constant in NED (Section V)",
                        series)
    import tomllib
    sc = load_scenario(tomllib.loads(text))
    cfg = loop_config(sc)
    from usbl_homing.engine.simulation import current_at
    v, vdot, _ = current_at(150.0, cfg.current_table)
    np.testing.assert_allclose(v, [0.15, -0.25, 0.25])
    np.testing.assert_allclose(vdot, [0.003, 0.005, -0.005])
    np.testing.assert_allclose(current_at(500.0, cfg.current_table)[0], [0.3, 0.0, 0.0])
    traj = simulate(dataclasses.replace(sc, t_max=300.0))
    k = np.searchsorted(traj["t"], 150.0)
    np.testing.assert_allclose(traj.columns("vc_n", "vc_e", "vc_d")[k], [0.15, -0.25, 0.25])
    # a series that reaches V_d is a warning naming the times, not an error
    fast = text.replace("[0.3, 0.0, 0.0]]", "[2.5, 0.0, 0.0]]")
    with pytest.warns(CurrentWarning, match=r"t = 200 s"):
        load_scenario(tomllib.loads(fast))


def test_current_conditions_are_checked_at_load(tmp_path):
    import tomllib
    base = preset_text("paper-2")
    bad = base.replace("velocity_ned_mps = [0.0, -1.0, 0.0]", "velocity_ned_mps = [0.0, -2.0, 0.5]")
    with pytest.raises(ScenarioError, match=r"current.velocity_ned_mps.*2.06.*below.*2"):
        load_scenario(tomllib.loads(bad))
    with pytest.raises(ScenarioError, match="observer.k_obs"):
        load_scenario(tomllib.loads(base.replace("k_obs = 10.0", "k_obs = -1.0")))
    with pytest.raises(ScenarioError, match="current.model"):
        load_scenario(tomllib.loads(base.replace("[current]", '[current]\nmodel = "tidal"')))
    # with a current, R_min is that of (23): twice (14)
    with pytest.raises(ScenarioError, match=r"condition \(23\)"):
        load_scenario(tomllib.loads(base.replace('stop_radius_m = "r_min"', "stop_radius_m = 6.0")))
    sc = load_scenario("paper-2")
    assert sc.r_min == pytest.approx(2 * load_scenario("paper-1").r_min)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_scenario("paper-2")
