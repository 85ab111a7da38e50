"""Cramér-Rao bounds: one USBL fix's direction and range from the array geometry and the
TOA noise, and the posterior Cramér-Rao bound (PCRB) of a whole track of the navigation
filter's system (navigation.py).

One fix. The data are the receivers' times of arrival t_i with independent noise σ_t, used
through their differences only (any common offset cancels, as in every TDOA of eq. 3), and
the range ρ_a from the array centre with noise σ_ρ (the travel time's common mode). For the
transponder at e_a (array frame, about the array centre) the Fisher information is

    J(e_a) = Jtᵀ Π Jt / σ_t² + d dᵀ / σ_ρ²,      Π = I - 1 1ᵀ / N,

with Jt = ∂t/∂e_a the array's measurement model: plane-wave, t_i = -dᵀ r_i / V_S, rows
-(r_i - d dᵀ r_i)ᵀ / (ρ V_S) (no range information: J's TDOA part lies in the plane normal
to d, and the bound on d is the constrained one, U (Uᵀ Rᵀ Π R U)⁻¹ Uᵀ V_S² σ_t², U a basis
of that plane); spherical, t_i = |e_a - r_i| / V_S, rows (e_a - r_i)ᵀ / (|e_a - r_i| V_S).
CRB(e_a) = J⁻¹, CRB(d) = Pd J⁻¹ Pd / ρ² (Pd = I - d dᵀ), CRB(ρ) = dᵀ J⁻¹ d.

The track. For x_{k+1} = Φ_k x_k + b_k + w_k, w_k ~ N(0, Q_k), and measurements of Fisher
information I_k(x_k), Tichavský, Muravchik and Nehorai's recursion
J_{k+1} = D22 - D21 (J_k + D11)⁻¹ D12, D11 = Φᵀ Q⁻¹ Φ, D12 = D21ᵀ = -Φᵀ Q⁻¹,
D22 = Q⁻¹ + I_{k+1}, evaluated along the true trajectory (Φ from the true ω, Q and I at the
true state), is for this linear system with additive noise the same as the covariance form
P⁻ = Φ P Φᵀ + Q, P = (P⁻⁻¹ + I)⁻¹ (by the matrix inversion lemma; a test compares them),
which also holds for a singular Q (no current walk and no gyro noise).
Approximation: the gyro's noise term of Q depends on p (σ_ω |p|); it is evaluated at the
true state and treated as additive (the information that Q's dependence on x itself carries,
½ tr(Q⁻¹ ∂Q Q⁻¹ ∂Q) ~ 2/|p|² a step, is left out: 2e-4 m⁻² at 100 m against a fix's
~0.4 m⁻²).
"""

from collections import namedtuple

import numpy as np

from .navigation import fix_covariance, process_noise, transition
from ..model.usbl import MEASUREMENT_MODELS

FixBound = namedtuple("FixBound", ["position_cov", "direction_cov", "direction_rms",
                                   "range_sd", "fisher"])


def _model(array, model):
    m = array.measurement_model if model is None else model
    if m not in MEASUREMENT_MODELS:
        raise ValueError(f"model: must be one of {sorted(MEASUREMENT_MODELS)}, got {m!r}")
    return m


def toa_jacobian(array, e_a, model=None):
    """∂t/∂e_a (N x 3) of the times of arrival (the module's docstring)."""
    m = _model(array, model)
    e_a = np.asarray(e_a, dtype=float)
    r = array.receivers_m
    c = array.sound_speed_mps
    rho = np.linalg.norm(e_a)
    d = e_a / rho
    if m == "plane-wave":
        return -(r - np.outer(r @ d, d)) / (rho * c)
    g = e_a - r
    return g / (np.linalg.norm(g, axis=1)[:, None] * c)


def fix_fisher(array, e_a, toa_sigma, range_sigma, model=None):
    """Fisher information (3x3, m⁻²) of one fix on e_a (array frame, about the centre), from
    N times of arrival with noise ``toa_sigma`` (s) used through their differences, and the
    range with noise ``range_sigma`` (m)."""
    if not (toa_sigma > 0 and range_sigma > 0):
        raise ValueError(f"toa_sigma, range_sigma: must be > 0, got {toa_sigma!r}, "
                         f"{range_sigma!r}; e.g. 1e-6 s and 1.5 m")
    e_a = np.asarray(e_a, dtype=float)
    Jt = toa_jacobian(array, e_a, model)
    N = Jt.shape[0]
    Pi = np.eye(N) - np.full((N, N), 1.0 / N)
    d = e_a / np.linalg.norm(e_a)
    return Jt.T @ Pi @ Jt / toa_sigma ** 2 + np.outer(d, d) / range_sigma ** 2


def fix_crb(array, e_a, toa_sigma, range_sigma, model=None):
    """The Cramér-Rao bound of one fix of a transponder at e_a (array frame, about the
    array centre): FixBound(position_cov (3x3, m²), direction_cov (3x3, of the unit
    direction), direction_rms = sqrt(trace direction_cov) (rad, the bound on the RMS of
    |d̂ - d|), range_sd (m), fisher)."""
    e_a = np.asarray(e_a, dtype=float)
    J = fix_fisher(array, e_a, toa_sigma, range_sigma, model)
    C = np.linalg.inv(J)
    C = 0.5 * (C + C.T)
    rho = np.linalg.norm(e_a)
    d = e_a / rho
    Pd = np.eye(3) - np.outer(d, d)
    Cd = Pd @ C @ Pd / rho ** 2
    return FixBound(C, Cd, float(np.sqrt(np.trace(Cd))), float(np.sqrt(d @ C @ d)), J)


def tight_information(array, p_body, toa_sigma, range_sigma):
    """The tight measurement's Fisher information on the filter's state [p, v_c] (6x6):
    the one-fix J at e_a = p - mount in the p block."""
    out = np.zeros((6, 6))
    out[:3, :3] = fix_fisher(array, np.asarray(p_body, float) - array.mount_m, toa_sigma,
                             range_sigma)
    return out


def loose_information(p_body, mount, dir_cov, range_sigma):
    """The loose measurement's information on [p, v_c] (6x6): R⁻¹ of the fix at p
    (navigation.fix_covariance) in the p block."""
    out = np.zeros((6, 6))
    R = fix_covariance(np.asarray(p_body, float), np.asarray(mount, float),
                       np.ascontiguousarray(dir_cov, dtype=float), float(range_sigma))
    out[:3, :3] = np.linalg.inv(R)
    return out


def pcrb_track(P0, U, X_true, information, q, have_fix=None, form="covariance"):
    """The PCRB (K+1, 6, 6) of the filter's state along a true track.

    ``P0``: the prior covariance (6x6) at instant 0; ``U`` (K, 7): [v_r, ω, dt] held over
    each step (ω the true rate); ``X_true`` (K+1, 6): the true [p, v_c] at each instant;
    ``information``: a function of the true state (6,) giving the measurement's Fisher
    information (6x6, e.g. ``lambda x: tight_information(array, x[:3], σ_t, σ_ρ)``), or an
    array (K+1, 6, 6); ``q``: (q_v, q_w, q_c) as in navigation.predict; ``have_fix``
    (K+1 bools, default all): the instants with a measurement. The bound at instant k is
    after that instant's measurement, as the filters' P. ``form``: "covariance" (any Q) or
    "information" (Tichavský, Muravchik and Nehorai's recursion written out: needs Q
    nonsingular)."""
    U = np.asarray(U, dtype=float)
    X_true = np.asarray(X_true, dtype=float)
    K = U.shape[0]
    if X_true.shape != (K + 1, 6):
        raise ValueError(f"X_true: must be ({K + 1}, 6) for {K} steps, got {X_true.shape}")
    if form not in ("covariance", "information"):
        raise ValueError(f"form: must be \"covariance\" or \"information\", got {form!r}")
    have = np.ones(K + 1, bool) if have_fix is None else np.asarray(have_fix, bool)
    q_v, q_w, q_c = (float(v) for v in q)

    def info(k):
        if callable(information):
            return np.asarray(information(X_true[k]), float)
        return np.asarray(information[k], float)

    out = np.empty((K + 1, 6, 6))
    J = np.linalg.inv(np.asarray(P0, float))
    if have[0]:
        J = J + info(0)
    out[0] = np.linalg.inv(J)
    for k in range(K):
        om = np.ascontiguousarray(U[k, 3:6])
        dt = float(U[k, 6])
        F = transition(om, dt)
        Q = process_noise(np.ascontiguousarray(X_true[k]), om, dt, q_v, q_w, q_c)
        I_next = info(k + 1) if have[k + 1] else np.zeros((6, 6))
        if form == "covariance":
            Pm = F @ np.linalg.inv(J) @ F.T + Q
            J = np.linalg.inv(0.5 * (Pm + Pm.T)) + I_next
        else:
            Qi = np.linalg.inv(Q)
            D11 = F.T @ Qi @ F
            D12 = -F.T @ Qi
            D22 = Qi + I_next
            J = D22 - D12.T @ np.linalg.solve(J + D11, D12)
        J = 0.5 * (J + J.T)
        out[k + 1] = np.linalg.inv(J)
    return out
