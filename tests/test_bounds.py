"""Cramér-Rao bounds (bounds.py): one fix's bound against a numerical Fisher information of
the array's own measurement model, the raw fix of eq. (4) against the bound, the PCRB
recursion in its two forms, and the filters' errors against the PCRB along a true track."""

import numpy as np
import pytest
from scipy.linalg import expm

from usbl_homing.control import bounds
from usbl_homing.control import navigation as nav
from usbl_homing.rotations import skew
from usbl_homing.sensing.sensors import direction_covariance
from usbl_homing.model.usbl import ReceiverArray, estimate_position_from_times, hemisphere17, measure

SIG_V, SIG_W, SIG_T, SIG_R = 0.01, np.deg2rad(0.1), 1e-6, 1.5  # paper-3's sensors
T = 0.1
DIRECTIONS = {"on-axis": [1.0, 0.0, 0.0], "off-axis": [1.0, 1.0, 0.5]}


def array(model):
    return ReceiverArray(hemisphere17(0.2), measurement_model=model)


@pytest.mark.parametrize("model", ["plane-wave", "spherical"])
@pytest.mark.parametrize("rho", [5.0, 100.0, 500.0])
def test_fix_fisher_is_the_numerical_fisher_of_the_array_model(model, rho):
    """J from the closed-form Jacobian equals Jᵀ Σ⁺ J of central finite differences of
    usbl.measure (the N(N-1)/2 TDOA of eq. 3, Σ = σ² B Bᵀ, and the range)."""
    arr = array(model)
    ua = arr.arrays()
    n = arr.n_receivers
    B = np.zeros((ua.pair_i.size, n))
    B[np.arange(ua.pair_i.size), ua.pair_i] = 1.0
    B[np.arange(ua.pair_i.size), ua.pair_j] = -1.0
    Sigma_pinv = np.linalg.pinv(SIG_T ** 2 * B @ B.T)
    for d in DIRECTIONS.values():
        e = rho * np.array(d) / np.linalg.norm(d)
        h = 1e-4 * rho
        Jd = np.empty((B.shape[0], 3))
        Jr = np.empty(3)
        for i in range(3):
            dp, rp = measure(e + h * np.eye(3)[i], ua)
            dm, rm = measure(e - h * np.eye(3)[i], ua)
            Jd[:, i] = (dp - dm) / (2 * h)
            Jr[i] = (rp - rm) / (2 * h)
        numeric = Jd.T @ Sigma_pinv @ Jd + np.outer(Jr, Jr) / SIG_R ** 2
        J = bounds.fix_fisher(arr, e, SIG_T, SIG_R)
        assert np.allclose(J, numeric, rtol=1e-6, atol=1e-9 * np.abs(numeric).max())
        crb = bounds.fix_crb(arr, e, SIG_T, SIG_R)
        assert np.allclose(crb.position_cov, np.linalg.inv(numeric), rtol=1e-5,
                           atol=1e-9 * np.abs(crb.position_cov).max())


def test_plane_wave_direction_bound_closed_form():
    """Plane-wave: the bound on d is the constrained one, V_S² σ² U (Uᵀ Rᵀ Π R U)⁻¹ Uᵀ, the
    same at any range, and the range's is σ_ρ."""
    arr = array("plane-wave")
    r = arr.receivers_m
    Pi = np.eye(17) - 1.0 / 17
    d = np.array([1.0, 1.0, 0.5]) / 1.5
    U = np.linalg.svd(np.eye(3) - np.outer(d, d))[0][:, :2]
    Cd = 1500.0 ** 2 * SIG_T ** 2 * U @ np.linalg.inv(U.T @ r.T @ Pi @ r @ U) @ U.T
    for rho in (10.0, 500.0):
        b = bounds.fix_crb(arr, rho * d, SIG_T, SIG_R)
        assert np.allclose(b.direction_cov, Cd, rtol=1e-9, atol=1e-18)
        assert b.range_sd == pytest.approx(SIG_R, rel=1e-12)


def raw_fix_direction_rms(arr, e, n_seeds, seed):
    """RMS of |d̂ - d| of the package's raw fix (eqs. 4 and 24 from the receivers' times,
    usbl.estimate_position_from_times) over seeded TOA and range noise."""
    ua = arr.arrays()
    rng = np.random.default_rng(seed)
    rho = np.linalg.norm(e)
    d = e / rho
    if arr.measurement_model == "plane-wave":
        t0 = -(arr.receivers_m @ d) / arr.sound_speed_mps
    else:
        t0 = np.linalg.norm(e - arr.receivers_m, axis=1) / arr.sound_speed_mps
    err = np.empty(n_seeds)
    for s in range(n_seeds):
        t = t0 + SIG_T * rng.standard_normal(t0.size)
        _, d_hat, _ = estimate_position_from_times(t, rho + SIG_R * rng.standard_normal(), ua)
        err[s] = np.linalg.norm(d_hat - d)
    return float(np.sqrt(np.mean(err ** 2)))


@pytest.mark.parametrize("model", ["plane-wave", "spherical"])
@pytest.mark.parametrize("rho", [100.0, 500.0])
@pytest.mark.parametrize("where", sorted(DIRECTIONS))
def test_the_raw_fix_against_the_one_fix_bound(model, rho, where):
    """200 seeds: the raw fix's direction error within 1.1x the bound. It is the normalised
    least squares of eq. (4), whose first-order covariance Pd C_d Pd (C_d =
    sensors.direction_covariance) equals the bound where d is a principal axis of the
    array's Rᵀ Π R (on the axis: ratio 1) and exceeds it elsewhere (off the axis [1, 1, 0.5]: 1.065);
    the Monte Carlo agrees with that first-order ratio."""
    arr = array(model)
    d = np.array(DIRECTIONS[where]) / np.linalg.norm(DIRECTIONS[where])
    e = rho * d
    bound = bounds.fix_crb(arr, e, SIG_T, SIG_R).direction_rms
    Pd = np.eye(3) - np.outer(d, d)
    first_order = np.sqrt(np.trace(Pd @ direction_covariance(arr, SIG_T) @ Pd)) / bound
    ratio = raw_fix_direction_rms(arr, e, 200, seed=21) / bound
    assert ratio < 1.1
    assert ratio == pytest.approx(first_order, rel=0.08)  # 200 seeds: ~3.5 % of spread
    assert first_order == pytest.approx(1.0 if where == "on-axis" else 1.065, abs=1e-3)


def test_pcrb_covariance_form_equals_the_information_recursion():
    """Tichavský-Muravchik-Nehorai's J_{k+1} = D22 - D21 (J_k + D11)⁻¹ D12 (needs Q⁻¹: a
    current walk and gyro noise) and the covariance form give the same bound."""
    X, U = circling_truth(100.0, 30.0, 200)
    arr = array("plane-wave")
    q = (SIG_V ** 2 * T, SIG_W ** 2 * T, 1e-5)
    info = lambda x: bounds.tight_information(arr, x[:3], SIG_T, SIG_R)
    have = np.arange(201) % 3 == 0
    P0 = np.diag([4.0] * 3 + [0.04] * 3)
    a = bounds.pcrb_track(P0, U, X, info, q, have_fix=have, form="covariance")
    b = bounds.pcrb_track(P0, U, X, info, q, have_fix=have, form="information")
    assert np.allclose(a, b, rtol=1e-6, atol=1e-12)


def test_pcrb_of_a_linear_gaussian_case_is_the_kalman_covariance():
    """With a constant R and no gyro noise, nothing in the Kalman filter's P depends on the
    data: the PCRB is that P (two codes: bounds' numpy recursion, the compiled filter)."""
    X, U = circling_truth(100.0, 30.0, 300)
    arr = array("plane-wave")
    q = (SIG_V ** 2 * T, 0.0, 0.0)
    R = nav.fix_covariance(X[0, :3], np.zeros(3), direction_covariance(arr, SIG_T), SIG_R)
    info = np.zeros((301, 6, 6))
    info[:, :3, :3] = np.linalg.inv(R)
    P0 = np.diag([4.0] * 3 + [0.04] * 3)
    B = bounds.pcrb_track(P0, U, X, info, q)
    x = X[0].copy()
    P = P0.copy()
    status = nav.new_status()
    for k in range(301):
        nav.update_fix_R(x, P, X[k, :3], R, 0.0, 0, status)
        assert np.allclose(P, B[k], rtol=1e-8, atol=1e-14)
        if k < 300:
            nav.predict(x, P, U[k, :3], U[k, 3:6], U[k, 6], *q)


def circling_truth(rho_h, dz, K, u=2.0, vc_ned=(0.0, -0.2, 0.0)):
    """A vehicle circling a transponder (horizontal radius ``rho_h``, ``dz`` below) at
    ``u`` m/s through the water, yaw rate u/ρ_h, in a current: the true [p, v_c] in the
    body frame at each instant from the NED geometry, and the true inputs."""
    om = np.array([0.0, 0.0, u / rho_h])
    vr = np.array([u, 0.0, 0.0])
    vc = np.array(vc_ned)
    Rs = expm(skew(om) * T)
    M = np.zeros((6, 6))
    M[:3, :3] = skew(om)
    M[:3, 3:] = np.eye(3)
    Gp = expm(M * T)[:3, 3:]  # ∫₀ᵀ e^{S(ω) s} ds
    R = np.eye(3)
    pos = np.array([0.0, -rho_h, 0.0])
    tgt = np.array([0.0, 0.0, dz])
    X = np.empty((K + 1, 6))
    for k in range(K + 1):
        X[k, :3] = R.T @ (tgt - pos)
        X[k, 3:] = R.T @ vc
        pos = pos + R @ Gp @ vr + T * vc
        R = R @ Rs
    return X, np.tile(np.r_[vr, om, T], (K, 1))


def filters_against_pcrb(rho, n_seeds=200, K=600, seed=7):
    """Both filters over ``n_seeds`` seeds of paper-3's sensor noise along one circling
    track at about ``rho`` m (60 s at 10 Hz); returns their RMS position errors, the PCRB's
    sqrt(trace) per instant, and the tight filter's NEES and both NIS."""
    X, U = circling_truth(rho, 30.0, K)
    arr = array("plane-wave")
    ua = arr.arrays()
    Cd = direction_covariance(arr, SIG_T)
    q = (SIG_V ** 2 * T, SIG_W ** 2 * T, 0.0)
    P0 = np.diag([4.0] * 3 + [0.04] * 3)
    L0 = np.linalg.cholesky(P0)
    rng = np.random.default_rng(seed)
    have = np.ones(K + 1, bool)
    d = X[:, :3] / np.linalg.norm(X[:, :3], axis=1)[:, None]
    t_true = -(d @ arr.receivers_m.T) / arr.sound_speed_mps
    rho_true = np.linalg.norm(X[:, :3], axis=1)
    se_t = np.zeros(K + 1)
    se_l = np.zeros(K + 1)
    nees_t = np.zeros(K + 1)
    nis_t, nis_l = [], []
    for _ in range(n_seeds):
        Um = U.copy()
        Um[:, :3] += SIG_V * rng.standard_normal((K, 3))
        Um[:, 3:6] += SIG_W * rng.standard_normal((K, 3))
        times = t_true + SIG_T * rng.standard_normal(t_true.shape)
        rho_m = rho_true + SIG_R * rng.standard_normal(K + 1)
        g = times @ ua.GB.T  # eq. (4) from the times, then (24)
        E = rho_m[:, None] * g / np.linalg.norm(g, axis=1)[:, None]
        x0 = X[0] + L0 @ rng.standard_normal(6)
        XT, PT, NT, _ = nav.run_tight_track(x0, P0, Um, have, times, rho_m, ua, SIG_T, SIG_R,
                                            *q, 0.0, 0)
        XL, _, NL, _ = nav.run_fix_track(x0, P0, Um, have, E, ua.mount, Cd, SIG_R, *q, 0.0, 0)
        se_t += np.sum((XT[:, :3] - X[:, :3]) ** 2, axis=1)
        se_l += np.sum((XL[:, :3] - X[:, :3]) ** 2, axis=1)
        err = XT - X
        nees_t += np.einsum("ki,kij,kj->k", err, np.linalg.inv(PT), err)
        nis_t.append(NT)
        nis_l.append(NL)
    B = bounds.pcrb_track(P0, U, X, lambda x: bounds.tight_information(arr, x[:3], SIG_T,
                                                                       SIG_R), q)
    bound = np.sqrt(np.trace(B[:, :3, :3], axis1=1, axis2=2))
    return (np.sqrt(se_t / n_seeds), np.sqrt(se_l / n_seeds), bound, nees_t / n_seeds,
            np.mean(nis_t, axis=0), np.mean(nis_l, axis=0))


@pytest.mark.parametrize("rho", [100.0, 500.0])
def test_filters_against_the_posterior_bound(rho):
    """200 seeds: each filter's RMS position error within 1.2x the PCRB at the end of a
    60-s track at 100 m and at 500 m (and on average over its second half), and the tight
    filter's mean NEES and both mean NIS at the end inside their 95 % χ² intervals."""
    rms_t, rms_l, bound, nees_t, nis_t, nis_l = filters_against_pcrb(rho)
    half = slice(len(bound) // 2, None)
    for rms in (rms_t, rms_l):
        assert 0.85 < rms[-1] / bound[-1] < 1.2
        assert 0.9 < np.mean(rms[half] / bound[half]) < 1.2
    lo, hi = nav.chi2_mean_interval(6, 200)
    assert lo < nees_t[-1] < hi
    lo, hi = nav.chi2_mean_interval(17, 200)
    assert lo < nis_t[-1] < hi
    lo, hi = nav.chi2_mean_interval(3, 200)
    assert lo < nis_l[-1] < hi


def test_the_kalman_filter_beats_observer_25_on_the_same_data():
    """(25) is a fixed-gain observer of the same system (k_obs = 10, paper-3), the Kalman
    filter the minimum-variance linear one: on the same 50 seeds of paper-3's noise at
    100 m, its errors in p and v_c over 30-60 s are smaller (the measured ratios, 200 seeds:
    0.19 against 1.11 m, 0.014 against 0.112 m/s; docs/navigation.md)."""
    from usbl_homing.control.observer import observer_step
    K = 600
    X, U = circling_truth(100.0, 30.0, K)
    arr = array("plane-wave")
    ua = arr.arrays()
    Cd = direction_covariance(arr, SIG_T)
    q = (SIG_V ** 2 * T, SIG_W ** 2 * T, 0.0)
    P0 = np.diag([4.0] * 3 + [0.04] * 3)
    rng = np.random.default_rng(17)
    d = X[:, :3] / np.linalg.norm(X[:, :3], axis=1)[:, None]
    t_true = -(d @ arr.receivers_m.T) / arr.sound_speed_mps
    se = np.zeros((4, K + 1))
    for _ in range(50):
        Um = U.copy()
        Um[:, :3] += SIG_V * rng.standard_normal((K, 3))
        Um[:, 3:6] += SIG_W * rng.standard_normal((K, 3))
        times = t_true + SIG_T * rng.standard_normal(t_true.shape)
        rho_m = np.linalg.norm(X[:, :3], axis=1) + SIG_R * rng.standard_normal(K + 1)
        g = times @ ua.GB.T
        E = rho_m[:, None] * g / np.linalg.norm(g, axis=1)[:, None]
        x0 = X[0] + np.linalg.cholesky(P0) @ rng.standard_normal(6)
        XK = nav.run_fix_track(x0, P0, Um, np.ones(K + 1, bool), E, ua.mount, Cd, SIG_R, *q,
                               0.0, 0)[0]
        XO = np.empty((K + 1, 6))
        XO[0] = np.r_[E[0], x0[3:]]
        for k in range(K):
            XO[k + 1] = observer_step(XO[k], E[k], Um[k, :3], Um[k, 3:6], 10.0, T)
        for i, Z in enumerate((XK, XO)):
            se[2 * i] += np.sum((Z[:, :3] - X[:, :3]) ** 2, axis=1)
            se[2 * i + 1] += np.sum((Z[:, 3:] - X[:, 3:]) ** 2, axis=1)
    rms = np.sqrt(se[:, K // 2:] / 50).mean(axis=1)
    assert rms[0] < 0.5 * rms[2] and rms[1] < 0.5 * rms[3]
