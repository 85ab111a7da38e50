"""A known current that varies in NED, exactly (issue 8, item 3): with the generalised ω_l
(docs/theory-currents.md) the closed loop follows Appendix E for a C² current; the
observer's error follows Theorem 2's system forced by the current's rate. References: scipy's
CubicSpline for the current, scipy's solve_ivp for the error systems written from the paper."""

import tomllib

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from conftest import user_loop
from test_known_current import Z_NAMES, appendix_e_rhs, deviation_from_appendix_e
from usbl_homing.engine.runner import loop_config, simulate
from usbl_homing.scenario import ScenarioError, load_scenario, preset_text
from usbl_homing.engine.simulation import current_at, current_pieces

# Irregular knots; the spline reaches |v_c| = 1.19 m/s (0.59 V_d) and |v̇_c| = 0.0099 m/s².
TIMES = [0.0, 37.0, 96.0, 138.0, 223.0, 276.0, 350.0, 445.0]
VELOCITIES = [[0.3, -1.15, 0.0], [0.45, -0.95, 0.1], [0.6, -0.62, 0.05], [0.6, -0.32, -0.1],
              [0.38, 0.1, -0.05], [0.1, 0.33, 0.1], [-0.25, 0.5, 0.0], [-0.5, 0.3, 0.1]]
SPLINE = CubicSpline(TIMES, VELOCITIES, bc_type="clamped")
T_RUN = 440.0  # inside the knots: the current is C² over the whole run


def series_text(preset, interpolation="cubic", times=TIMES, velocities=VELOCITIES, t_max=T_RUN):
    text = preset_text(preset).replace(
        "velocity_ned_mps = [0.0, -1.0, 0.0]   # constant in NED (Section V)",
        f'model = "series"\ninterpolation = "{interpolation}"\ntimes_s = {list(times)}\n'
        f"velocities_ned_mps = {[list(v) for v in velocities]}")
    return text.replace("t_max_s = 1500.0", f"t_max_s = {t_max}")


def test_series_spans_the_asked_ranges():
    t = np.linspace(0.0, T_RUN, 20001)
    assert 0.55 * 2.0 <= np.max(np.linalg.norm(SPLINE(t), axis=1)) <= 0.6 * 2.0
    assert 0.009 <= np.max(np.linalg.norm(SPLINE(t, 1), axis=1)) <= 0.01


def test_cubic_pieces_are_scipys_clamped_spline(rng):
    samples = np.column_stack([TIMES, VELOCITIES])
    table = current_pieces(samples, "cubic")
    for t in np.concatenate([rng.uniform(0.0, 445.0, 200), TIMES[:-1]]):
        c, c_dot, c_ddot = current_at(t, table)
        np.testing.assert_allclose(c, SPLINE(t), rtol=0, atol=1e-13)
        np.testing.assert_allclose(c_dot, SPLINE(t, 1), rtol=0, atol=1e-15)
        np.testing.assert_allclose(c_ddot, SPLINE(t, 2), rtol=0, atol=1e-16)
    # held outside the samples, with no rate, once the C² transition of one end segment
    # (37 s before, 95 s after) is over; at the end samples v̈_c is the spline's (issue 21)
    for t, end in ((-37.0, 0), (-40.0, 0), (540.0, -1), (900.0, -1)):
        c, c_dot, c_ddot = current_at(t, table)
        np.testing.assert_array_equal(c, VELOCITIES[end])
        assert not np.any(c_dot) and not np.any(c_ddot)
    for t, end in ((0.0, 0), (445.0, -1)):
        c, c_dot, c_ddot = current_at(t, table)
        np.testing.assert_array_equal(c, VELOCITIES[end])
        np.testing.assert_allclose(c_dot, 0.0, atol=1e-15)
        np.testing.assert_allclose(c_ddot, SPLINE(t, 2), rtol=0, atol=1e-16)
    # linear: np.interp, the segment's slope, no second derivative
    lin = current_pieces(samples, "linear")
    for t in rng.uniform(0.0, 445.0, 50):
        c, c_dot, c_ddot = current_at(t, lin)
        k = np.searchsorted(TIMES, t, side="right") - 1
        expect = [np.interp(t, TIMES, np.asarray(VELOCITIES)[:, i]) for i in range(3)]
        np.testing.assert_allclose(c, expect, atol=1e-14)
        np.testing.assert_allclose(c_dot, (np.subtract(VELOCITIES[k + 1], VELOCITIES[k]))
                                   / (TIMES[k + 1] - TIMES[k]), atol=1e-15)
        assert not np.any(c_ddot)


def test_interpolation_key_is_checked():
    with pytest.raises(ScenarioError, match="current.interpolation"):
        load_scenario(tomllib.loads(series_text("paper-2-known", interpolation="spline")))
    text = preset_text("paper-2-known").replace("[current]", '[current]\ninterpolation = "cubic"')
    with pytest.raises(ScenarioError, match="current.interpolation: unknown key"):
        load_scenario(tomllib.loads(text))  # a constant current has nothing to interpolate


@pytest.fixture(scope="module")
def cubic_known():
    sc = load_scenario(tomllib.loads(series_text("paper-2-known")))
    return sc, simulate(sc)


def test_cubic_known_current_follows_appendix_e(cubic_known):
    sc, traj = cubic_known
    np.testing.assert_allclose(traj.columns("vc_n", "vc_e", "vc_d"), SPLINE(traj["t"]),
                               atol=1e-12)
    err = deviation_from_appendix_e(traj, sc.gains)
    assert err <= 1e-6, err
    assert np.max(np.abs(traj.columns(*Z_NAMES)[0])) > 0.1


def test_cubic_known_current_in_the_step_api_is_the_simulator():
    """HomingController.derivative fed the current and its two NED rates gives the
    simulator's command at the same state."""
    from usbl_homing.controller import HomingController, Measurement
    from usbl_homing.engine.runner import initial_state
    from usbl_homing.engine.simulation import evaluate
    from usbl_homing.rotations import quat_to_rotmat
    from usbl_homing.model.usbl import measure
    sc = load_scenario(tomllib.loads(series_text("paper-2-known")))
    cfg = loop_config(sc)
    X = initial_state(sc, cfg)
    t = 60.0
    out = evaluate(t, X, np.array([1.0, 0, 0, 0]), cfg)
    tau, z = out[1], out[3]
    ctl = HomingController.from_scenario(sc)
    ctl.d2 = X[13:16].copy()
    R = quat_to_rotmat(X[3:7])
    tdoa, rng_m = measure(R.T @ (sc.target_ned - X[0:3]), cfg.usbl)
    m = Measurement(tdoa, rng_m, X[7:10], X[10:13], X[3:7], SPLINE(t), SPLINE(t, 1),
                    SPLINE(t, 2))
    cmd, _ = ctl.derivative(m)
    np.testing.assert_allclose(cmd.tau, tau, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cmd.z, z, atol=1e-12)


def observer_error_ned(traj):
    return np.column_stack([traj.columns("etil_n", "etil_e", "etil_d"),
                            traj.columns("vc_n", "vc_e", "vc_d")
                            - traj.columns("vc_hat_n", "vc_hat_e", "vc_hat_d")])


@pytest.mark.parametrize("estimate_rate", ["certainty-equivalence", "observer"])
def test_observer_error_follows_theorem_2_forced_by_the_current_rate(estimate_rate):
    """z_obs = [R ẽ; R ṽ_c] obeys ż_obs = A z_obs + [0; ċ], A = [[-k_obs I, -I], [I, 0]]
    (the proof of Theorem 2 with v_c varying in NED), whatever the law does."""
    text = series_text("paper-2").replace(
        "initial_current_body_mps = [0.0, 0.0, 0.0]",
        f'initial_current_body_mps = [0.0, 0.0, 0.0]\nestimate_rate = "{estimate_rate}"')
    sc = load_scenario(tomllib.loads(text))
    assert sc.estimate_rate == estimate_rate
    traj = simulate(sc)
    Zobs = observer_error_ned(traj)
    k = sc.k_obs
    I3 = np.eye(3)
    A = np.block([[-k * I3, -I3], [I3, 0 * I3]])

    def rhs(t, z):
        return A @ z + np.concatenate([np.zeros(3), SPLINE(t, 1)])

    t = traj["t"]
    sol = solve_ivp(rhs, (0.0, t[-1]), Zobs[0], t_eval=t, method="DOP853", rtol=1e-12,
                    atol=1e-14)
    err = np.max(np.abs(sol.y.T - Zobs))
    assert err <= 1e-6, err
    # the forcing matters: the unforced system of Theorem 2 misses by far more
    late = t > 100.0
    assert np.max(np.abs(Zobs[late, 3:6])) > 1e-4  # the lag: ṽ_c → k_obs ċ for a slow ċ


def test_linear_series_is_exact_between_knots_only():
    """Linear interpolation: v̇_c jumps at the knots, so ω_l (and z4) jump there; between
    knots the loop follows Appendix E. Knots on the time grid, logged every step."""
    text = series_text("paper-2-known", interpolation="linear", t_max=300.0).replace(
        "log_every = 10", "log_every = 1")
    sc = load_scenario(tomllib.loads(text))
    traj = simulate(sc)
    t = traj["t"]
    Z = traj.columns(*Z_NAMES)
    rhs = appendix_e_rhs(np.asarray(sc.gains.K2), np.asarray(sc.gains.K3), sc.gains.k1)
    inside, jumps = 0.0, []
    edges = [0.0] + [tk for tk in TIMES[1:] if tk < t[-1]] + [t[-1]]
    for a, b in zip(edges[:-1], edges[1:]):
        ia, ib = np.searchsorted(t, a - 1e-9), np.searchsorted(t, b - 1e-9)
        seg = slice(ia, ib + 1)  # up to the next knot's row, which the next segment owns
        sol = solve_ivp(rhs, (t[ia], t[ib]), Z[ia], t_eval=t[seg], method="DOP853",
                        rtol=1e-12, atol=1e-14)
        inside = max(inside, np.max(np.abs(sol.y.T[:-1] - Z[ia:ib])))
        if b < t[-1]:
            jumps.append(np.max(np.abs(sol.y.T[-1] - Z[ib])))
    assert inside <= 1e-6, inside
    assert min(jumps) > 1e-5, jumps  # the knots are visible: the identity breaks there
    print(f"linear series: max |z - App. E| between knots {inside:.2e}; jumps at knots "
          + ", ".join(f"{j:.2e}" for j in jumps))


# ---------------------------------------------------------------- eq. (27): the estimate's rate

def test_estimate_rate_key_is_checked():
    text = preset_text("paper-2").replace("k_obs = 10.0", 'k_obs = 10.0\nestimate_rate = "fast"')
    with pytest.raises(ScenarioError, match="observer.estimate_rate: must be one of"):
        load_scenario(tomllib.loads(text))
    assert load_scenario("paper-2").estimate_rate == "certainty-equivalence"  # the default


def test_observer_rate_brings_the_noise_free_loop_closer_to_appendix_e():
    """paper-2, first 300 s (the observer's transient): the whole rate of (25) accounts for
    the estimate's motion in NED, certainty equivalence does not (measured: 9.8e-3 against
    0.11; docs/theory-currents.md)."""
    import dataclasses
    errs = {}
    for rate in ("certainty-equivalence", "observer"):
        sc = dataclasses.replace(load_scenario("paper-2"), estimate_rate=rate, t_max=300.0)
        errs[rate] = deviation_from_appendix_e(simulate(sc), sc.gains)
    assert errs["observer"] < 0.2 * errs["certainty-equivalence"], errs
    assert 1e-3 < errs["observer"] < 2e-2 and 0.05 < errs["certainty-equivalence"] < 0.2


@pytest.mark.parametrize("rate", ["certainty-equivalence", "observer"])
def test_step_api_estimate_rate_reproduces_the_sampled_simulator(rate):
    """HomingController(estimate_rate=...) in a user's 100 Hz loop gives the simulator's
    sampled run, with a fix every instant and every 5th. (At 10 Hz the "observer" rate
    diverges at this range: docs/theory-currents.md.)"""
    import dataclasses
    from conftest import variant
    for fix_every in (1, 5):
        base = variant("paper-2", mode="sampled", control_period=0.01, t_max=10.0,
                       log_every=1, estimate_rate=rate)
        sc = dataclasses.replace(base, realism=dataclasses.replace(
            base.realism, ping_period=0.01 * fix_every))
        traj = simulate(sc)
        assert traj["t"][-1] == pytest.approx(10.0) and np.all(np.isfinite(traj.data))
        taus, x = user_loop(sc, 1000, fix_every=fix_every)
        np.testing.assert_allclose(taus, traj.columns("tau_u", "tau_p", "tau_q", "tau_r")[:1000],
                                   rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(x, traj.final_state[0:13], rtol=1e-9, atol=1e-8)


def test_gauss_markov_cubic_known_current_follows_appendix_e():
    """Gauss-Markov samples (τ = 50 s, σ = 0.1 m/s, every 5 s) through the clamped spline:
    a C² current whose rate reaches ~1e-2 m/s², and the loop follows Appendix E."""
    text = preset_text("paper-2-known").replace(
        "velocity_ned_mps = [0.0, -1.0, 0.0]   # constant in NED (Section V)",
        'model = "gauss-markov"\ninterpolation = "cubic"\nvelocity_ned_mps = [0.0, -0.5, 0.0]\n'
        "time_constant_s = 50.0\nsigma_mps = 0.1\nsample_period_s = 5.0").replace(
        "t_max_s = 1500.0", "t_max_s = 300.0")
    sc = load_scenario(tomllib.loads(text))
    traj = simulate(sc, seed=3)
    samples = sc.current.table(300.0, np.random.default_rng(np.random.SeedSequence(3)))
    spline = CubicSpline(samples[:, 0], samples[:, 1:4], bc_type="clamped")
    np.testing.assert_allclose(traj.columns("vc_n", "vc_e", "vc_d"), spline(traj["t"]),
                               atol=1e-12)  # the run's own draw, splined as scipy does
    assert np.max(np.linalg.norm(spline(traj["t"], 1), axis=1)) > 5e-3
    err = deviation_from_appendix_e(traj, sc.gains)
    assert err <= 1e-6, err


def test_plant_step_mean_is_the_exact_integral_of_a_cubic(rng):
    """Sampled mode: the current enters ṗ additively; RK4's weighted mean (Simpson) of a cubic
    over a step inside one spline segment is its exact mean."""
    from usbl_homing.engine.simulation import current_step_mean
    table = current_pieces(np.column_stack([TIMES, VELOCITIES]), "cubic")
    out = np.empty(3)
    for t in rng.uniform(0.0, 440.0, 100):
        dt = 0.37
        if np.any((np.asarray(TIMES) > t) & (np.asarray(TIMES) < t + dt)):
            continue
        current_step_mean(t, dt, table, out)
        exact = (SPLINE.antiderivative()(t + dt) - SPLINE.antiderivative()(t)) / dt
        np.testing.assert_allclose(out, exact, rtol=0, atol=1e-12)


def test_step_api_refuses_a_bad_current_rate():
    from usbl_homing.controller import HomingController, Measurement
    from usbl_homing.model.usbl import measure
    from usbl_homing.model.vehicle import ParameterError
    sc = load_scenario("paper-2-known")
    ctl = HomingController.from_scenario(sc)
    e = np.array([300.0, 200.0, 100.0])
    tdoa, rho = measure(e, loop_config(sc).usbl)
    base = dict(tdoa_s=tdoa, range_m=rho, velocity_water_mps=np.zeros(3),
                angular_velocity_radps=np.zeros(3), attitude_quat=np.array([1.0, 0, 0, 0]),
                current_ned_mps=np.array([0.0, -1.0, 0.0]))
    with pytest.raises(ParameterError, match="current_rate_ned_mps2"):
        ctl.step(Measurement(**base, current_rate_ned_mps2=[0.0, np.nan, 0.0]), 0.1)
    with pytest.raises(ParameterError, match="current_accel_ned_mps3"):
        ctl.step(Measurement(**base, current_accel_ned_mps3=[0.0, 1.0]), 0.1)
    with pytest.raises(ParameterError, match="estimate_rate"):
        HomingController(sc.gains, sc.vehicle, sc.array, "observer", estimate_rate="fast")
