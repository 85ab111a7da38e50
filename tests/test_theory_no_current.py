"""The code against the theory of Section IV: Appendix E, V2 of (15), Theorem 1."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import Z_COLUMNS, variant
from usbl_homing.control.homing import error_dynamics
from usbl_homing.engine.runner import gain_arrays, simulate
from usbl_homing.scenario import load_scenario


def appendix_e_solution(traj, gains):
    """Appendix E integrated independently (scipy DOP853) from the logged z(0)."""
    Z = traj.columns(*Z_COLUMNS)
    t = traj["t"]
    g = gain_arrays(gains)
    sol = solve_ivp(lambda _, z: error_dynamics(z, g), (0.0, t[-1]), Z[0], t_eval=t,
                    method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success
    return sol.y.T, Z


def appendix_e_reference(z, K2, K3, k1):
    """Appendix E written out again here, term by term from the paper, to check
    ``error_dynamics`` itself."""
    z1, z2, z3, z4 = z[0], z[1], z[2:5], z[5:8]
    a = K2 @ z3 + z4
    return np.concatenate([[-k1 * z1], [0.5 * (z3 @ K2 @ z3 + z3 @ z4)],
                           -0.5 * ((z2 + 1) * a + np.cross(a, z3)), z3 - K3 @ z4])


def test_error_dynamics_is_appendix_e(rng):
    sc = load_scenario("paper-1")
    g = gain_arrays(sc.gains)
    for _ in range(50):
        z = rng.normal(size=8)
        np.testing.assert_allclose(error_dynamics(z, g),
                                   appendix_e_reference(z, sc.gains.K2, sc.gains.K3,
                                                        sc.gains.k1), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("fixture", ["paper1", "close_range"])
def test_logged_errors_follow_appendix_e(fixture, request):
    traj = request.getfixturevalue(fixture)
    sc = load_scenario(traj.scenario)
    assert traj.reached
    ref, Z = appendix_e_solution(traj, sc.gains)
    assert np.max(np.abs(ref - Z)) <= 1e-6


def test_close_range_has_fast_induced_rotation(close_range):
    # The close-range case is only a stronger check if ω_l really moves: the turn rates
    # exceed 1 deg/s and the range falls below 10 m.
    assert np.max(np.abs(close_range.columns("p", "q", "r"))) > np.deg2rad(1.0)
    assert np.min(close_range["rho"]) < 10.0


@pytest.mark.parametrize("fixture", ["paper1", "close_range"])
def test_lyapunov_v2_nonincreasing_and_rate(fixture, request):
    traj = request.getfixturevalue(fixture)
    sc = load_scenario(traj.scenario)
    V2 = traj["V2"]
    Z = traj.columns(*Z_COLUMNS)
    # V2 of Section IV from the logged z.
    V2_ref = 0.5 * Z[:, 0] ** 2 + Z[:, 1] ** 2 + np.sum(Z[:, 2:5] ** 2, 1) + 0.5 * np.sum(
        Z[:, 5:8] ** 2, 1)
    np.testing.assert_allclose(V2, V2_ref, rtol=1e-12, atol=1e-15)
    assert np.all(np.diff(V2) <= 1e-12 * V2[0])
    # All but the slow surge term (z1 = z1(0) e^{-k1 t}) has died out by the end.
    assert V2[-1] - 0.5 * Z[-1, 0] ** 2 < 1e-2 * V2[0]
    # (15): V̇2 = -k1 z1² - z3ᵀK2z3 - z4ᵀK3z4, against a central difference of the log.
    t = traj["t"]
    K2, K3 = sc.gains.K2, sc.gains.K3
    rate = (-sc.gains.k1 * Z[:, 0] ** 2 - np.einsum("ni,ij,nj->n", Z[:, 2:5], K2, Z[:, 2:5])
            - np.einsum("ni,ij,nj->n", Z[:, 5:8], K3, Z[:, 5:8]))
    fd = (V2[2:] - V2[:-2]) / (t[2:] - t[:-2])
    sl = slice(20, -2)  # away from the first fast transient of z4
    assert np.max(np.abs(fd[sl] - rate[1:-1][sl])) <= 1e-3 * np.max(np.abs(rate))


def test_surge_error_decays_exponentially(paper1):
    sc = load_scenario("paper-1")
    t, z1 = paper1["t"], paper1["z1"]
    np.testing.assert_allclose(z1, z1[0] * np.exp(-sc.gains.k1 * t), rtol=1e-9, atol=1e-12)
    assert z1[0] == pytest.approx(-sc.gains.desired_speed)  # starts at rest


@pytest.mark.parametrize("initial_sway", [False, True])
def test_sway_heave_converge_theorem_1(initial_sway, paper1):
    """Far from the target (ρ >> R_min) the sway and heave velocities die out (Theorem 1).
    Close to R_min they need not: ω_l grows like 1/ρ, which the close-range run shows."""
    if initial_sway:
        traj = simulate(variant("paper-1", velocity0_body=np.array([1.0, 0.4, -0.3]),
                                rate0_body=np.array([0.03, -0.04, 0.08])))
    else:
        traj = paper1
    assert traj.reached
    v, w = traj["v"], traj["w"]
    t = traj["t"]
    late = t > 0.7 * t[-1]
    assert np.max(np.abs(v[late])) < 1e-2 * max(np.max(np.abs(v)), 1e-3)
    assert np.max(np.abs(w[late])) < 1e-2 * max(np.max(np.abs(w)), 1e-3)
    # The x-axis points at the target: z3 -> 0 and q0 -> ±1.
    assert np.max(np.abs(traj.columns("z3_x", "z3_y", "z3_z")[-1])) < 1e-3


def test_spherical_wave_deviation_within_derived_bound():
    """With exact spherical times of arrival the estimator's plane-wave assumption errs by
    at most ``direction_error_bound(ρ)`` (∝ a/ρ), and z leaves Appendix E by no more than the
    worst direction error met so far; the deviation grows about linearly with the array size."""
    worst = {}
    for radius in (0.1, 0.2):
        sc = variant("close-range", measurement_model="spherical", radius=radius)
        traj = simulate(sc)
        ref, Z = appendix_e_solution(traj, sc.gains)
        dev = np.maximum.accumulate(np.max(np.abs(ref - Z), axis=1))
        bound = np.maximum.accumulate(sc.array.direction_error_bound(traj["rho"]))
        assert np.all(dev <= bound)
        worst[radius] = dev[-1]
        assert dev[-1] > 1e-7  # the effect is really there (plane-wave gives ~1e-7 or less)
    assert 1.4 < worst[0.2] / worst[0.1] < 3.0
