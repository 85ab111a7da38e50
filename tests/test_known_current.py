"""A known current is used as given (issue 8, item 2): the estimate guard of eq. (27) is for
estimates only; a known current just below V_d reaches the law unchanged, and the closed loop
still follows Appendix E. Every reference here is written from the paper, integrated by scipy."""

import tomllib

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from usbl_homing.control.homing import homing_law
from usbl_homing.engine.runner import loop_config, simulate
from usbl_homing.scenario import CurrentWarning, load_scenario, preset_text

Z_NAMES = ["z1", "z2", "z3_x", "z3_y", "z3_z", "z4_x", "z4_y", "z4_z"]


def appendix_e_rhs(K2, K3, k1):
    """The closed-loop error system of Appendix E, written from the paper:
    ż1 = -k1 z1; ż2 = ½(z3ᵀK2z3 + z3ᵀz4); ż3 = -½[(z2+1)(K2z3+z4) + S(K2z3+z4)z3];
    ż4 = z3 - K3z4."""
    def rhs(_, z):
        z1, z2, z3, z4 = z[0], z[1], z[2:5], z[5:8]
        a = K2 @ z3 + z4
        return np.concatenate([[-k1 * z1], [0.5 * (z3 @ K2 @ z3 + z3 @ z4)],
                               -0.5 * ((z2 + 1.0) * a + np.cross(a, z3)), z3 - K3 @ z4])
    return rhs


def deviation_from_appendix_e(traj, gains, t_end=None):
    """max |z(t) - z_E(t)| with z_E Appendix E integrated by scipy from the logged z(0)."""
    t = traj["t"]
    Z = traj.columns(*Z_NAMES)
    if t_end is not None:
        keep = t <= t_end
        t, Z = t[keep], Z[keep]
    sol = solve_ivp(appendix_e_rhs(np.asarray(gains.K2), np.asarray(gains.K3), gains.k1),
                    (0.0, t[-1]), Z[0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success
    return float(np.max(np.abs(sol.y.T - Z)))


def known_current_text(current_ned, extra=""):
    """paper-2-known with another constant current (TOML, as a user would write it)."""
    text = preset_text("paper-2-known").replace(
        "velocity_ned_mps = [0.0, -1.0, 0.0]   # constant in NED (Section V)",
        f"velocity_ned_mps = {list(map(float, current_ned))}")
    return text.replace("t_max_s = 1500.0", "t_max_s = 300.0") + extra


# 0.95 V_d (V_d = 2 m/s), across the line of sight and against it: the vehicle crabs
# hard and the current a guard at 0.9 V_d would have clipped is the one the law needs.
FAST = 1.9 * np.array([0.6, -0.8, 0.0])


def test_known_current_at_095_vd_is_a_warning_naming_r_min_of_23():
    veh = load_scenario("paper-2-known").vehicle
    r23 = 2.0 * veh.M[0, 0] * 2.0 / min(veh.linear_damping[1], veh.linear_damping[2])  # (23)
    named = f"R_min = {r23:.4g} m of \\(23\\)"
    with pytest.warns(CurrentWarning, match="used as given.*" + named):
        sc = load_scenario(tomllib.loads(known_current_text(FAST)))
    assert sc.gains.current_limit == 0.9 and sc.r_min == pytest.approx(r23)
    # below current_limit V_d: no warning at all
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_scenario(tomllib.loads(known_current_text(0.85 * 2.0 * np.array([0.6, -0.8, 0]))))
    # with the observer the text says the guard will scale the estimate back
    text = known_current_text(FAST).replace('current = "known"', 'current = "observer"')
    with pytest.warns(CurrentWarning, match="estimate guard.*" + named):
        load_scenario(tomllib.loads(text))


def test_known_current_at_095_vd_reaches_the_law_unchanged_and_follows_appendix_e():
    with pytest.warns(CurrentWarning):
        sc = load_scenario(tomllib.loads(known_current_text(FAST)))
    traj = simulate(sc)
    # the law used the true current, not a scaled-back one
    used = traj.columns("vc_hat_n", "vc_hat_e", "vc_hat_d")
    np.testing.assert_allclose(used, np.tile(FAST, (used.shape[0], 1)), rtol=0, atol=1e-12)
    assert not np.any(traj["guarded"])
    # the vehicle really manoeuvres: its heading swings far from the line of sight
    assert np.ptp(traj["yaw"]) > np.deg2rad(30)
    err = deviation_from_appendix_e(traj, sc.gains)
    assert err <= 1e-6, err
    assert np.max(np.abs(traj.columns(*Z_NAMES)[0])) > 0.1  # z(0) is far from zero


def test_the_guard_flag_separates_estimates_from_known_currents():
    """At 0.95 V_d: as an estimate (guard) the law uses the current scaled back to
    current_limit V_d along its direction - exactly the law given that scaled current as
    known; as a known current it is used as given. Beyond V_d (outside Appendix G's domain)
    a known current is guarded too, and the output stays finite."""
    sc = load_scenario("paper-2-known")
    cfg = loop_config(sc)
    Vd, lim = sc.gains.desired_speed, sc.gains.current_limit
    rng = np.random.default_rng(8)
    for _ in range(20):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        common = (d, 150.0, np.array([1.8, 0.1, -0.05]))
        rest = (np.zeros(3), np.zeros(3), rng.normal(size=3) * 0.05, np.eye(3),
                np.cross(d, u), np.array([1.0, 0, 0, 0]), cfg.gains, cfg.veh_law,
                np.zeros(3), False)
        est = homing_law(*common, 0.95 * Vd * u, *rest, True)
        known = homing_law(*common, 0.95 * Vd * u, *rest, False)
        scaled = homing_law(*common, lim * Vd * u, *rest, False)
        assert est[7] and not known[7] and not scaled[7]
        np.testing.assert_allclose(est[0], scaled[0], rtol=1e-12, atol=1e-9)
        assert np.max(np.abs(known[0] - est[0])) > 1e-6 * np.max(np.abs(known[0]))
        beyond = homing_law(*common, 1.5 * Vd * u, *rest, False)
        assert beyond[7] and np.all(np.isfinite(beyond[0]))


def test_a_cubic_series_overshooting_its_samples_is_warned():
    """Samples below current_limit V_d whose clamped spline goes above V_d between them:
    the warning says so (and the law guards the current there, as the test above shows)."""
    text = preset_text("paper-2-known").replace(
        "velocity_ned_mps = [0.0, -1.0, 0.0]   # constant in NED (Section V)",
        'model = "series"\ninterpolation = "cubic"\ntimes_s = [0.0, 10.0, 11.0, 30.0]\n'
        "velocities_ned_mps = [[0.0, 0.0, 0.0], [1.75, 0.0, 0.0], [-1.75, 0.0, 0.0], "
        "[0.0, 0.0, 0.0]]")
    from scipy.interpolate import CubicSpline
    spline = CubicSpline([0.0, 10.0, 11.0, 30.0], [0.0, 1.75, -1.75, 0.0], bc_type="clamped")
    peak = np.max(np.abs(spline(np.linspace(0.0, 30.0, 30001))))
    assert peak >= 2.0  # the overshoot is real
    with pytest.warns(CurrentWarning, match=r"between samples.*V_d = 2 m/s") as rec:
        load_scenario(tomllib.loads(text))
    assert len(rec) == 1
    assert f"{peak:.3g}"[:3] in str(rec[0].message)
