"""The navigation filters (navigation.py): the exact transition, the process noise, the
consistency of the Kalman filter on a linear-Gaussian case, its steady state against the
discrete Riccati equation, late fixes, the χ² gate, the filtered stop rule, and observer
(25) as a fixed-gain member of the same family."""

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are, solve_discrete_are
from scipy.spatial.transform import Rotation

from usbl_homing.control import navigation as nav
from usbl_homing.rotations import skew
from usbl_homing.sensing.sensors import direction_covariance
from usbl_homing.model.usbl import ReceiverArray, hemisphere17, measure

ARRAY = ReceiverArray(hemisphere17(0.2))
SIG_V, SIG_W, SIG_T, SIG_R = 0.01, np.deg2rad(0.1), 1e-6, 1.5  # paper-3's sensors
T = 0.1


def system_matrix(omega):
    """A of (N1): ẋ = A x + [-v_r; 0], x = [p, v_c]."""
    S = skew(np.asarray(omega, float))
    A = np.zeros((6, 6))
    A[:3, :3] = -S
    A[:3, 3:] = -np.eye(3)
    A[3:, 3:] = -S
    return A


def van_loan_q(A, Gn, W, h):
    """∫₀ʰ e^{A s} Gn W Gnᵀ e^{Aᵀ s} ds by Van Loan's matrix exponential."""
    n = A.shape[0]
    C = np.zeros((2 * n, 2 * n))
    C[:n, :n] = -A
    C[:n, n:] = Gn @ W @ Gn.T
    C[n:, n:] = A.T
    Ex = expm(C * h)
    return Ex[n:, n:].T @ Ex[:n, n:]


@pytest.mark.parametrize("omega", [[0.03, -0.02, 0.05], [1e-6, 0.0, 2e-6], [0.0, 0.0, 0.0],
                                   [0.0, 0.0, 3.0]])
def test_transition_is_the_matrix_exponential(omega):
    om = np.array(omega, float)
    for h in (0.01, 0.1, 0.37):
        A = system_matrix(om)
        assert np.allclose(nav.transition(om, h), expm(A * h), rtol=0, atol=1e-15)
        M = np.zeros((6, 6))
        M[:3, :3] = -skew(om)
        M[:3, 3:] = np.eye(3)
        _, G = nav.rotation_blocks(om, h)
        assert np.allclose(G, expm(M * h)[:3, 3:], rtol=0, atol=1e-15)  # Γ = ∫ e^{-S s} ds


GL_NODES, GL_WEIGHTS = np.polynomial.legendre.leggauss(5)


def _ned_truth(K, h, seed=0):
    """A vehicle in NED with piecewise-constant (v_r, ω), integrated on the rotation group
    (scipy Rotation) with the position from an augmented matrix exponential: the transponder
    in the body frame and the body-frame current at each instant."""
    rng = np.random.default_rng(seed)
    tgt = np.array([120.0, -40.0, 60.0])
    vc_ned = np.array([0.3, -0.8, 0.05])
    R = Rotation.from_euler("ZYX", [0.4, 0.1, -0.05])
    pos = np.zeros(3)
    U = np.empty((K, 7))
    X = np.empty((K + 1, 6))
    for k in range(K + 1):
        Rm = R.as_matrix()
        X[k, :3] = Rm.T @ (tgt - pos)
        X[k, 3:] = Rm.T @ vc_ned
        if k == K:
            break
        om = np.array([0.05 * np.sin(0.01 * k), 0.03 * np.cos(0.02 * k), 0.1 * np.sin(0.005 * k)])
        om += 0.01 * rng.standard_normal(3)
        vr = np.array([1.8, 0.1 * np.sin(0.03 * k), 0.05])
        U[k] = np.r_[vr, om, h]
        # ∫₀ʰ R e^{S(ω) s} v_r ds by 5-point Gauss-Legendre (error ~1e-20 for |ω| h < 0.03)
        swept = Rotation.from_rotvec(np.outer(0.5 * h * (1.0 + GL_NODES), om)).apply(vr)
        pos = pos + Rm @ (0.5 * h * GL_WEIGHTS @ swept) + h * vc_ned
        R = R * Rotation.from_rotvec(om * h)  # R(t+h) = R e^{S(ω) h}
    return X, U


def test_prediction_is_the_ned_kinematics_without_noise():
    X, U = _ned_truth(600, T)
    x = X[0].copy()
    P = np.eye(6)
    for k in range(600):
        nav.predict(x, P, U[k, :3], U[k, 3:6], U[k, 6], 1e-5, 0.0, 0.0)
    assert np.allclose(x, X[-1], rtol=0, atol=1e-9)  # 60 s, ~150 m: exact for held inputs


def test_process_noise_against_van_loan():
    om = np.array([0.04, -0.03, 0.08])
    x = np.array([100.0, 20.0, -30.0, 0.5, -0.3, 0.1])
    A = system_matrix(om)
    Gn = np.zeros((6, 9))
    Gn[:3, :3] = np.eye(3)
    Gn[:3, 3:6] = -skew(x[:3])
    Gn[3:, 3:6] = -skew(x[3:])
    Gn[3:, 6:] = np.eye(3)
    q_v, q_w, q_c = SIG_V ** 2 * T, SIG_W ** 2 * T, 1e-6
    for h in (0.01, 0.1):
        exact = van_loan_q(A, Gn, np.diag([q_v] * 3 + [0.0] * 3 + [q_c] * 3), h)
        Q = nav.process_noise(x, om, h, q_v, 0.0, q_c)
        assert np.allclose(Q, exact, rtol=0, atol=1e-13 * np.abs(exact).max())
        full = van_loan_q(A, Gn, np.diag([q_v] * 3 + [q_w] * 3 + [q_c] * 3), h)
        Q = nav.process_noise(x, om, h, q_v, q_w, q_c)
        # the gyro part by the midpoint rule, G frozen: O(h²) relative
        assert np.abs(Q - full).max() < 1e-3 * h * h * np.abs(full).max() / 0.01


def _linear_gaussian_runs(n_seeds, K, seed):
    """Truth drawn from the discrete model itself (Φ by scipy's expm, Q by Van Loan, a
    constant R): the case where a Kalman filter is exactly consistent."""
    rng = np.random.default_rng(seed)
    q_v, q_c = SIG_V ** 2 * T, 1e-4
    R = nav.fix_covariance(np.array([60.0, 30.0, 20.0]), np.zeros(3),
                           direction_covariance(ARRAY, SIG_T), SIG_R)
    P0 = np.diag([4.0] * 3 + [0.04] * 3)
    x_true = np.tile([60.0, 30.0, 20.0, 0.3, -0.5, 0.0], (n_seeds, 1))
    x_hat = x_true + rng.standard_normal((n_seeds, 6)) @ np.linalg.cholesky(P0).T
    Ps = np.repeat(P0[None], n_seeds, axis=0)
    Lr = np.linalg.cholesky(R)
    NEES = np.empty((K, n_seeds))
    NIS = np.empty((K, n_seeds))
    status = np.zeros((n_seeds, nav.N_STATUS))
    Gn = np.zeros((6, 6))
    Gn[:3, :3] = np.eye(3)
    Gn[3:, 3:] = np.eye(3)
    W = np.diag([q_v] * 3 + [q_c] * 3)
    vr = np.array([1.5, 0.0, 0.1])
    for k in range(K):
        if k % 30 == 0:  # ω changes every 3 s: linear time-varying
            om = np.array([0.02 * np.sin(0.5 * k), 0.01, 0.05 * np.cos(0.3 * k)])
            A = system_matrix(om)
            F = expm(A * T)
            Q = van_loan_q(A, Gn, W, T)
            Aug = np.zeros((7, 7))  # the held input as a 7th state: b = ∫ e^{A s} [-v_r; 0] ds
            Aug[:6, :6] = A
            Aug[:3, 6] = -vr
            b = expm(Aug * T)[:6, 6]
            LQ = np.linalg.cholesky(Q)
        x_true = x_true @ F.T + b + rng.standard_normal((n_seeds, 6)) @ LQ.T
        y = x_true[:, :3] + rng.standard_normal((n_seeds, 3)) @ Lr.T
        for s in range(n_seeds):
            nav.predict(x_hat[s], Ps[s], vr, om, T, q_v, 0.0, q_c)
            _, NIS[k, s] = nav.update_fix_R(x_hat[s], Ps[s], y[s], R, 0.0, 0, status[s])
            NEES[k, s] = nav.nees(x_hat[s], Ps[s], x_true[s])
    return NEES, NIS


def test_kalman_is_consistent_on_a_linear_gaussian_case():
    n, K = 100, 300
    NEES, NIS = _linear_gaussian_runs(n, K, seed=11)
    lo6, hi6 = nav.chi2_mean_interval(6, n)
    lo3, hi3 = nav.chi2_mean_interval(3, n)
    m_nees = NEES.mean(axis=1)
    m_nis = NIS.mean(axis=1)
    # each instant's 100-seed mean inside its 95 % interval about 95 % of the time
    assert np.mean((m_nees > lo6) & (m_nees < hi6)) >= 0.9
    assert np.mean((m_nis > lo3) & (m_nis < hi3)) >= 0.9
    # and the average over instants (no wider than one instant's interval) inside it too
    assert lo6 < m_nees.mean() < hi6 and lo3 < m_nis.mean() < hi3


def test_an_overconfident_filter_fails_the_same_check():
    """The check can fail: the same runs judged against a covariance a quarter too small."""
    NEES, _ = _linear_gaussian_runs(100, 60, seed=11)
    lo6, hi6 = nav.chi2_mean_interval(6, 100)
    assert not (lo6 < (NEES / 0.75).mean() < hi6)


def test_steady_state_is_the_discrete_riccati_solution():
    om = np.array([0.0, 0.01, 0.04])
    vr = np.array([1.5, 0.0, 0.0])
    q_v, q_c = SIG_V ** 2 * T, 1e-4
    R = nav.fix_covariance(np.array([80.0, -20.0, 30.0]), np.zeros(3),
                           direction_covariance(ARRAY, SIG_T), SIG_R)
    x = np.array([80.0, -20.0, 30.0, 0.0, 0.0, 0.0])
    P = np.diag([100.0] * 3 + [1.0] * 3)
    status = nav.new_status()
    for _ in range(4000):
        nav.predict(x, P, vr, om, T, q_v, 0.0, q_c)
        prior = P.copy()
        nav.update_fix_R(x, P, x[:3] + 0.1, R, 0.0, 0, status)
    F = nav.transition(om, T)
    Q = nav.process_noise(x, om, T, q_v, 0.0, q_c)
    H = np.hstack([np.eye(3), np.zeros((3, 3))])
    Pm = solve_discrete_are(F.T, H.T, Q, R)
    assert np.allclose(prior, Pm, rtol=1e-8, atol=1e-14)
    Pp = Pm - Pm @ H.T @ np.linalg.solve(H @ Pm @ H.T + R, H @ Pm)
    assert np.allclose(P, Pp, rtol=1e-8, atol=1e-14)


@pytest.mark.parametrize("omega", [[0.0, 0.0, 0.0], [0.1, -0.2, 0.3]])
def test_observer_25_is_a_stationary_kalman_filter(omega):
    """(25) is ê̇ = -v_r - v̂_c - S(ω)ê + k_obs (e - ê), v̂̇_c = -S(ω)v̂_c - (e - ê): the model
    (N1) with the constant gain [k_obs I; -I]. That is the continuous Kalman filter's
    stationary gain for isotropic densities q_p = r (k_obs² - 2) on p and q_c = r on v_c,
    for any ω (the rotation leaves isotropic blocks unchanged)."""
    k_obs, r = 10.0, 0.7
    A = system_matrix(omega)
    H = np.hstack([np.eye(3), np.zeros((3, 3))])
    Qc = np.diag([r * (k_obs ** 2 - 2)] * 3 + [r] * 3)
    P = solve_continuous_are(A.T, H.T, Qc, r * np.eye(3))
    L = P @ H.T / r
    assert np.allclose(L, np.vstack([k_obs * np.eye(3), -np.eye(3)]), atol=1e-9)


def _clean_fixes(K, seed, mode="kalman"):
    X, U = _ned_truth(K, T, seed=seed)
    rng = np.random.default_rng(seed + 100)
    Um = U.copy()
    Um[:, :3] += SIG_V * rng.standard_normal((K, 3))
    Um[:, 3:6] += SIG_W * rng.standard_normal((K, 3))
    d = X[:, :3] / np.linalg.norm(X[:, :3], axis=1)[:, None]
    times = -(d @ ARRAY.receivers_m.T) / ARRAY.sound_speed_mps
    times = times + SIG_T * rng.standard_normal(times.shape)
    rho = np.linalg.norm(X[:, :3], axis=1) + SIG_R * rng.standard_normal(K + 1)
    g = times @ ARRAY.arrays().GB.T
    E = rho[:, None] * g / np.linalg.norm(g, axis=1)[:, None]
    return X, Um, E, times, rho


def _filter(mode, x0, gate_probability=0.0, max_rejections=0, capacity=64):
    s = nav.NavigationSettings(mode, SIG_V, SIG_W, T, SIG_T, SIG_R,
                               gate_probability=gate_probability,
                               max_rejections=max_rejections, ring_capacity=capacity)
    return nav.NavigationFilter(s, ARRAY, x0, np.diag([4.0] * 3 + [0.04] * 3))


@pytest.mark.parametrize("mode", ["kalman", "tight"])
def test_a_late_fix_equals_the_fix_on_time(mode):
    """Fixes taken 0.04 s after a control instant and delivered 0.93 s later (the state
    brought forward through 9-10 control steps) give, to rounding, the filter that had each
    fix at its own time; applied as if fresh, they do not."""
    K = 300
    X, Um, E, times, rho = _clean_fixes(K, seed=3)
    meas = (lambda k: E[k]) if mode == "kalman" else (lambda k: (times[k], rho[k]))
    x0 = X[0] + np.array([1.0, -1.5, 0.5, 0.1, 0.0, -0.1])
    fix_steps = list(range(5, K - 15, 7))
    tau, latency = 0.04, 0.93
    on_time, late, fresh = _filter(mode, x0), _filter(mode, x0), _filter(mode, x0)
    pending = []
    for k in range(K):
        u = Um[k]
        if k in fix_steps:  # on time: the step split at the fix's instant
            on_time.predict(u[:3], u[3:6], tau)
            on_time.update(meas(k))
            on_time.predict(u[:3], u[3:6], T - tau)
            pending.append((k * T + tau + latency, k * T + tau, meas(k)))
        else:
            on_time.predict(u[:3], u[3:6], T)
        late.predict(u[:3], u[3:6], T)
        fresh.predict(u[:3], u[3:6], T)
        now = (k + 1) * T
        while pending and pending[0][0] <= now + 1e-9:
            _, t_fix, m = pending.pop(0)
            late.update(m, t=t_fix)
            fresh.update(m)
    assert not pending
    assert abs(late.t - on_time.t) < 1e-9
    assert late.status[nav.S_LATE] == len(fix_steps)
    assert np.allclose(late.x, on_time.x, rtol=0, atol=1e-9)
    assert np.allclose(late.P, on_time.P, rtol=0, atol=1e-12)
    assert np.abs(fresh.x - on_time.x).max() > 1e-3  # the test can fail


def test_a_fix_older_than_the_ring_or_the_last_fix_is_refused():
    X, Um, E, _, _ = _clean_fixes(40, seed=4)
    f = _filter("kalman", X[0], capacity=8)
    for k in range(20):
        f.predict(Um[k, :3], Um[k, 3:6], T)
    x = f.x.copy()
    accepted, nis = f.update(E[5], t=5 * T)  # 15 steps back, the ring holds 8
    assert not accepted and np.isnan(nis) and f.status[nav.S_REFUSED] == 1
    assert np.array_equal(f.x, x)
    assert f.update(E[15], t=15 * T)[0]  # inside the ring
    assert not f.update(E[14], t=14 * T)[0]  # older than the fix just applied
    assert f.status[nav.S_REFUSED] == 2 and f.status[nav.S_LATE] == 1


@pytest.mark.parametrize("mode", ["kalman", "tight"])
def test_the_gate_rejects_an_outlier_and_counts_it(mode):
    K = 200
    X, Um, E, times, rho = _clean_fixes(K, seed=5)
    f = _filter(mode, X[0], gate_probability=0.9999)
    for k in range(K + 1):
        if k == 120:  # 10 m off (the fix) or 10 m too long (the range)
            m = E[k] + np.array([0.0, 6.0, 8.0]) if mode == "kalman" else (times[k], rho[k] + 10.0)
            x_before = f.x.copy()
        else:
            m = E[k] if mode == "kalman" else (times[k], rho[k])
        accepted, nis = f.update(m)
        if k == 120:
            assert not accepted and nis > f.gate
            assert np.array_equal(f.x, x_before)
        if k < K:
            f.predict(Um[k, :3], Um[k, 3:6], T)
    assert f.status[nav.S_REJECTED] == 1
    assert f.status[nav.S_ACCEPTED] == K


def test_after_max_rejections_the_gate_accepts():
    K = 60
    X, Um, E, _, _ = _clean_fixes(K, seed=6)
    f = _filter("kalman", X[0], gate_probability=0.9999, max_rejections=3)
    verdicts = []
    for k in range(K + 1):
        shift = np.array([30.0, 0.0, 0.0]) if k >= 30 else np.zeros(3)  # the fixes jump 30 m
        verdicts.append(f.update(E[k] + shift)[0])
        if k < K:
            f.predict(Um[k, :3], Um[k, 3:6], T)
    assert all(verdicts[:30])
    assert verdicts[30:34] == [False, False, False, True]  # 3 rejected, then re-acquired


def test_the_stop_decision_on_a_known_case():
    x = np.array([3.0, 4.0, 0.0, 0.0, 0.0, 0.0])
    P = np.eye(6)
    P[:3, :3] = [[1.0, 0.5, 0.0], [0.5, 2.0, 0.0], [0.0, 0.0, 9.0]]
    rho, sig = nav.range_sigma(x, P)
    # d = (0.6, 0.8, 0): dᵀ P d = 0.36 + 2(0.48)(0.5) + 0.64(2) = 2.12
    assert rho == pytest.approx(5.0) and sig == pytest.approx(np.sqrt(2.12))
    assert nav.stop_decision(x, P, 8.0, 2.0)  # 5 + 2(1.456) = 7.912 < 8
    assert not nav.stop_decision(x, P, 7.9, 2.0)
    assert nav.stop_decision(x, P, 5.01, 0.0) and not nav.stop_decision(x, P, 5.0, 0.0)
    assert nav.range_sigma(np.zeros(6), P)[1] == pytest.approx(np.sqrt(12.0))


def test_the_range_sigma_is_the_spread_of_the_range():
    """σ_ρ = sqrt(d̂ᵀ P d̂) is the standard deviation of |p| for p ~ N(p̂, P) when the range is
    large against P's size (first order): Monte Carlo at 50 m, 1-2 m of spread."""
    rng = np.random.default_rng(8)
    x = np.array([30.0, -40.0, 0.0, 0.0, 0.0, 0.0])
    A = rng.standard_normal((3, 3))
    P = np.eye(6)
    P[:3, :3] = A @ A.T + np.eye(3)
    p = x[:3] + rng.standard_normal((200000, 3)) @ np.linalg.cholesky(P[:3, :3]).T
    assert nav.range_sigma(x, P)[1] == pytest.approx(np.linalg.norm(p, axis=1).std(), rel=0.02)


def test_chi2_quantile_against_scipy():
    from scipy.stats import chi2
    for dof in (1, 3, 6, 17, 600, 1700):
        for prob in (0.001, 0.025, 0.5, 0.975, 0.9999):
            assert nav.chi2_quantile(prob, dof) == pytest.approx(chi2.ppf(prob, dof), rel=1e-9)
    lo, hi = nav.chi2_mean_interval(6, 100)
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, 600) / 100, chi2.ppf(0.975, 600) / 100))


@pytest.mark.parametrize("field, value", [("dvl_sigma", -0.01), ("toa_sigma", 0.0),
                                          ("range_sigma", float("nan")),
                                          ("sample_period", 0.0), ("gate_probability", 1.0),
                                          ("mode", "ekf")])
def test_bad_settings_name_the_field(field, value):
    kw = dict(mode="kalman", dvl_sigma=SIG_V, gyro_sigma=SIG_W, sample_period=T,
              toa_sigma=SIG_T, range_sigma=SIG_R)
    kw[field] = value
    with pytest.raises(ValueError, match=f"^{field}:"):
        nav.NavigationSettings(**kw)


@pytest.mark.parametrize("mode", ["kalman", "tight"])
@pytest.mark.parametrize("model", ["plane-wave", "spherical"])
def test_a_lever_arm_is_handled(mode, model):
    """An array 1.2 m ahead of and 0.3 m below the body origin: noise-free fixes made as the
    package makes them (usbl.measure from the body-frame position, then eqs. 4 and 24 with
    the lever arm) bring both filters to the truth within 5 cm (the tight filter told the
    array sits at the origin ends 1.29 m off: a scratch run)."""
    from usbl_homing.model.usbl import estimate_position, times_of_arrival
    arr = ReceiverArray(hemisphere17(0.2), mount_m=[1.2, 0.0, 0.3], measurement_model=model)
    ua = arr.arrays()
    X, U = _ned_truth(300, T, seed=9)
    s = nav.NavigationSettings(mode, SIG_V, SIG_W, T, SIG_T, SIG_R)
    f = nav.NavigationFilter(s, arr, X[0] + np.array([2.0, -2.0, 1.0, 0.2, 0.0, 0.0]),
                             np.diag([4.0] * 3 + [0.04] * 3))
    for k in range(301):
        e_a = X[k, :3] - arr.mount_m
        if mode == "kalman":
            delta, rho_a = measure(X[k, :3], ua)
            f.update(estimate_position(delta, rho_a, ua)[0])
        else:
            if model == "plane-wave":
                t = -(arr.receivers_m @ (e_a / np.linalg.norm(e_a))) / arr.sound_speed_mps
            else:
                t = times_of_arrival(e_a, ua)
            f.update((t, np.linalg.norm(e_a)))
        if k < 300:
            f.predict(U[k, :3], U[k, 3:6], T)
    assert np.linalg.norm(f.x[:3] - X[-1, :3]) < 0.05
    assert f.status[nav.S_ACCEPTED] == 301


@pytest.mark.parametrize("model", ["plane-wave", "spherical"])
def test_the_tight_update_equals_all_tdoa_and_the_range_in_sequence(model):
    """update_tight's 3-vector reduction against the textbook EKF written out in numpy: the
    N-1 orthonormal contrasts of the times (white noise σ_t²; every TDOA's information) and
    the range as N scalar updates in sequence, linearised at the prior; same x, P and NIS."""
    arr = ReceiverArray(hemisphere17(0.2), mount_m=[0.5, 0.1, 0.2], measurement_model=model)
    ua = arr.arrays()
    rng = np.random.default_rng(12)
    n = arr.n_receivers
    U_, _, _ = np.linalg.svd(np.eye(n) - 1.0 / n)
    C = U_[:, :n - 1]  # Cᵀ C = I, Cᵀ 1 = 0
    for rho in (8.0, 100.0, 500.0):
        p_true = rho * np.array([0.8, -0.5, 0.33])
        x = np.r_[p_true + rng.standard_normal(3), 0.2, -0.1, 0.0]
        A = rng.standard_normal((6, 6))
        P = A @ A.T * 0.3 + np.diag([2.0] * 3 + [0.05] * 3)
        e_a = p_true - arr.mount_m
        t_true = (np.linalg.norm(e_a - arr.receivers_m, axis=1) if model == "spherical"
                  else -(arr.receivers_m @ (e_a / np.linalg.norm(e_a)))) / arr.sound_speed_mps
        times = t_true + 0.003 + SIG_T * rng.standard_normal(n)  # a common offset too
        rho_m = np.linalg.norm(e_a) + SIG_R * rng.standard_normal()
        # numpy reference
        ea_hat = x[:3] - arr.mount_m
        r_hat = np.linalg.norm(ea_hat)
        d_hat = ea_hat / r_hat
        if model == "spherical":
            g = ea_hat - arr.receivers_m
            t_hat = np.linalg.norm(g, axis=1) / arr.sound_speed_mps
            Jt = g / (np.linalg.norm(g, axis=1)[:, None] * arr.sound_speed_mps)
        else:
            t_hat = -(arr.receivers_m @ d_hat) / arr.sound_speed_mps
            Jt = -(arr.receivers_m - np.outer(arr.receivers_m @ d_hat, d_hat)) / (
                r_hat * arr.sound_speed_mps)
        H = np.zeros((n, 6))
        H[:n - 1, :3] = C.T @ Jt
        H[n - 1, :3] = d_hat
        nu0 = np.r_[C.T @ (times - t_hat), rho_m - r_hat]
        r = np.r_[[SIG_T ** 2] * (n - 1), SIG_R ** 2]
        xs, Ps, nis = x.copy(), P.copy(), 0.0
        for k in range(n):
            nu = nu0[k] - H[k] @ (xs - x)
            s = H[k] @ Ps @ H[k] + r[k]
            Kk = Ps @ H[k] / s
            nis += nu * nu / s
            xs = xs + Kk * nu
            Ps = Ps - np.outer(Kk, H[k] @ Ps)
        xt, Pt, status = x.copy(), P.copy(), nav.new_status()
        ok, nis_t = nav.update_tight(xt, Pt, times, rho_m, ua, SIG_T, SIG_R, 0.0, 0, status)
        assert ok and nis_t == pytest.approx(nis, rel=1e-7)
        assert np.allclose(xt, xs, rtol=0, atol=1e-9 * max(1.0, rho))
        assert np.allclose(Pt, 0.5 * (Ps + Ps.T), rtol=1e-7, atol=1e-12)


def test_settings_from_a_scenario_are_its_sensors():
    from usbl_homing.scenario import load_scenario
    sc = load_scenario("paper-3")
    s = nav.NavigationSettings.from_sensors("tight", sc.realism, sc.array, 0.1,
                                            gate_probability=0.999)
    assert (s.dvl_sigma, s.toa_sigma) == (0.01, 1e-6)
    assert s.gyro_sigma == pytest.approx(np.deg2rad(0.1))
    assert s.range_sigma == pytest.approx(1500.0 * 1e-3)  # V_S x the travel time's σ
    assert s.psd == pytest.approx((1e-5, np.deg2rad(0.1) ** 2 * 0.1, 0.0))
    assert s.gate_probability == 0.999


def test_the_first_fix_covariance():
    e = np.array([60.0, -80.0, 0.0])
    P0 = nav.initial_covariance(e, ARRAY, SIG_T, SIG_R, 0.5)
    d = e / 100.0
    assert d @ P0[:3, :3] @ d == pytest.approx(SIG_R ** 2)  # the range's noise along d
    u = np.array([0.0, 0.0, 1.0])  # across: ρ² times the direction's variance
    assert u @ P0[:3, :3] @ u == pytest.approx(1e4 * direction_covariance(ARRAY, SIG_T)[2, 2])
    assert np.allclose(P0[3:, 3:], 0.25 * np.eye(3)) and not P0[:3, 3:].any()


def test_bad_calls_name_the_argument():
    f = _filter("kalman", np.array([50.0, 0.0, 10.0, 0.0, 0.0, 0.0]))
    x = f.x.copy()
    for call, name in [(lambda: f.predict([1.0, 0.0], [0.0] * 3, T), "v_r"),
                       (lambda: f.predict([1.0] * 3, [0.0] * 3, 0.0), "dt"),
                       (lambda: f.update([1.0, np.nan, 0.0]), "e"),
                       (lambda: f.stop(5.0, -1.0), "k_sigma")]:
        with pytest.raises(ValueError, match=f"^{name}:"):
            call()
    assert np.array_equal(f.x, x)
    g = _filter("tight", np.array([50.0, 0.0, 10.0, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="^times:"):
        g.update((np.zeros(16), 50.0))
