"""Navigation filters between the USBL array and the law: the transponder's position and the
current in the body frame, driven by the DVL and the gyro (the sensor-based system behind
the observer (25)).

State ``x = [p (3), v_c (3)]`` (m, m/s), body frame FRD; ``p`` is the transponder's position
about the body origin (the e of eq. 24) and ``v_c`` the current. With the transponder fixed
and the current constant in NED:

    ṗ = -S(ω) p - v_r - v_c,     v̇_c = -S(ω) v_c                                     (N1)

driven by the measured ω (gyro) and v_r (DVL water track): linear in x, time-varying through
ω. Two measurement models:

- ``kalman`` (loose): y = e, the fix of eqs. (4) and (24), y = p + noise with
  R = ρ_a² Pd C_d Pd + σ_ρ² d_a d_aᵀ (Pd = I - d_a d_aᵀ; C_d the covariance of the
  unnormalised direction G Δ of eq. (4) from the TOA noise; σ_ρ the range noise); a linear
  Kalman update;
- ``tight``: y = [t, ρ_a], the receivers' times of arrival t (N, used through their
  differences: any common offset cancels, as in every TDOA of eq. 3) and the range from the
  array centre, through the array's own measurement model (usbl.times_into); an EKF,
  linearised at the prior, the N times and the range reduced exactly to their sufficient
  3-vector (update_tight).

Everything the control step calls is a compiled function over float64 arrays, the state in
arrays (x (6,), P (6,6), a status vector, a ring buffer of past steps), nothing else held;
``NavigationFilter`` is a thin Python wrapper for tests and the step API.

What is exact and what is approximate in the discretisation (inputs held over a step, as
the sampled loop holds each sample over the control period):
- the transition Φ(h) = exp(A h), A = [[-S, -I], [0, -S]], S = S(ω): exact,
  Φ = [[E, -h E], [0, E]] with E = exp(-S h) (Rodrigues), since blockdiag(-S, -S) commutes
  with the nilpotent part;
- the input term -Γ v_r, Γ = ∫₀ʰ exp(-S s) ds (closed form): exact;
- process noise: the DVL and gyro samples' errors modelled as white with spectral densities
  q_v = σ_v² T_s, q_w = σ_ω² T_s (T_s the sample period: a sample held over T_s moves p by
  T_s σ_v, variance T_s² σ_v² = q_v T_s), and an optional random walk of the current
  (q_c, (m/s)²/s). The DVL and current-walk parts of Q(h) are exact integrals (rotations keep
  an isotropic density isotropic); the gyro part, G_ω = [-S(p); -S(v_c)] (ω's error rotates
  p and v_c), is frozen at the prior estimate and integrated by the midpoint rule
  (error O(h³) of a term O(h)).
"""

import math
from dataclasses import dataclass

import numpy as np

from ..core.jit import njit
from ..model.usbl import times_into

# Status vector (float64, N_STATUS): counters and the last update's statistics.
S_ACCEPTED, S_REJECTED, S_CONSECUTIVE, S_LAST_NIS, S_LAST_DOF, S_T_LAST, S_LATE, S_REFUSED = \
    0, 1, 2, 3, 4, 5, 6, 7
N_STATUS = 8

# Ring buffer row of inputs: [v_r (3), ω (3), dt]
N_INPUT = 7

FILTERS = ("none", "kalman", "tight")


def new_status():
    """A fresh status vector: no update yet (time of the last fix -inf)."""
    s = np.zeros(N_STATUS)
    s[S_T_LAST] = -np.inf
    return s


# ---------------------------------------------------------------------------------------
# Discretisation of (N1)
# ---------------------------------------------------------------------------------------

@njit
def rotation_blocks(omega, dt):
    """E = exp(-S(ω) h) and Γ = ∫₀ʰ exp(-S(ω) s) ds (3x3 arrays) for h = ``dt``:
    E = I - a S + b S², Γ = h I - b S + c S² with θ = |ω| h,
    a = sin θ / |ω|, b = (1 - cos θ)/|ω|², c = (h - sin θ/|ω|)/|ω|² (Taylor series below
    θ = 1e-3, so ω = 0 is exact), and S² = ω ωᵀ - |ω|² I."""
    w0, w1, w2 = omega[0], omega[1], omega[2]
    wn2 = w0 * w0 + w1 * w1 + w2 * w2
    wn = np.sqrt(wn2)
    h = dt
    th = wn * h
    if th < 1e-3:
        t2 = th * th
        a = h * (1.0 - t2 / 6.0 * (1.0 - t2 / 20.0))
        b = h * h * (0.5 - t2 / 24.0 * (1.0 - t2 / 30.0))
        c = h * h * h * (1.0 / 6.0 - t2 / 120.0 * (1.0 - t2 / 42.0))
    else:
        a = np.sin(th) / wn
        b = (1.0 - np.cos(th)) / wn2
        c = (h - np.sin(th) / wn) / wn2
    w = (w0, w1, w2)
    E = np.empty((3, 3))
    G = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            eye = 1.0 if i == j else 0.0
            sij = _skew_entry(w, i, j)
            s2 = w[i] * w[j] - wn2 * eye
            E[i, j] = eye - a * sij + b * s2
            G[i, j] = h * eye - b * sij + c * s2
    return E, G


@njit
def _skew_entry(w, i, j):
    """S(w)[i, j] (S(w) y = w × y)."""
    if i == j:
        return 0.0
    if i == 0:
        return -w[2] if j == 1 else w[1]
    if i == 1:
        return w[2] if j == 0 else -w[0]
    return -w[1] if j == 0 else w[0]


@njit
def transition(omega, dt):
    """Φ(h) = exp(A h) of (N1) with ω held: [[E, -h E], [0, E]] (6x6, exact)."""
    E, _ = rotation_blocks(omega, dt)
    F = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            F[i, j] = E[i, j]
            F[i, 3 + j] = -dt * E[i, j]
            F[3 + i, 3 + j] = E[i, j]
    return F


@njit
def _add_process_noise(x, omega, dt, q_v, q_w, q_c, Q):
    """Q += Q(h) of one step from state ``x`` (the prior estimate) with ω held.
    DVL: q_v h I on p (exact). Current walk: q_c [[h³/3 I, -h²/2 I], [-h²/2 I, h I]]
    (exact). Gyro: q_w h M Mᵀ with M = Φ(h/2) [-S(p); -S(v_c)] (midpoint rule)."""
    h = dt
    for i in range(3):
        Q[i, i] += q_v * h + q_c * h * h * h / 3.0
        Q[i, 3 + i] -= q_c * h * h / 2.0
        Q[3 + i, i] -= q_c * h * h / 2.0
        Q[3 + i, 3 + i] += q_c * h
    if q_w > 0.0:
        E, _ = rotation_blocks(omega, 0.5 * h)
        p = (x[0], x[1], x[2])
        v = (x[3], x[4], x[5])
        # M = [[E, -h/2 E], [0, E]] [-S(p); -S(v_c)] = [E (-S(p) + h/2 S(v_c)); E (-S(v_c))]
        M = np.empty((6, 3))
        for i in range(3):
            for j in range(3):
                s0 = 0.0
                s1 = 0.0
                for k in range(3):
                    sp = _skew_entry(p, k, j)
                    sv = _skew_entry(v, k, j)
                    s0 += E[i, k] * (-sp + 0.5 * h * sv)
                    s1 -= E[i, k] * sv
                M[i, j] = s0
                M[3 + i, j] = s1
        for i in range(6):
            for j in range(6):
                Q[i, j] += q_w * h * (M[i, 0] * M[j, 0] + M[i, 1] * M[j, 1]
                                      + M[i, 2] * M[j, 2])


@njit
def process_noise(x, omega, dt, q_v, q_w, q_c):
    """Q(h) (6x6) of one step from state ``x`` (the prior estimate) with ω held
    (``_add_process_noise``)."""
    Q = np.zeros((6, 6))
    _add_process_noise(x, omega, dt, q_v, q_w, q_c, Q)
    return Q


@njit
def predict(x, P, v_r, omega, dt, q_v, q_w, q_c):
    """Advance x and P (in place) over ``dt`` with v_r and ω held:
    x ← Φ x + [-Γ v_r; 0], P ← Φ P Φᵀ + Q (Q at the prior x). Φ and the input term are
    exact for held inputs (see the module's docstring). Φ P Φᵀ by blocks: with
    P = [[A, B], [Bᵀ, C]], it is [[E M11 Eᵀ, E M12 Eᵀ], [., E C Eᵀ]] with
    M11 = A - h (B + Bᵀ) + h² C and M12 = B - h C."""
    if dt <= 0.0:
        return
    h = dt
    E, G = rotation_blocks(omega, h)
    Pn = np.zeros((6, 6))
    _add_process_noise(x, omega, h, q_v, q_w, q_c, Pn)
    M = np.empty((3, 3))
    EM = np.empty((3, 3))
    for blk in range(3):
        for k in range(3):
            for l in range(3):
                if blk == 0:
                    M[k, l] = (P[k, l] - h * (P[k, 3 + l] + P[3 + k, l])
                               + h * h * P[3 + k, 3 + l])
                elif blk == 1:
                    M[k, l] = P[k, 3 + l] - h * P[3 + k, 3 + l]
                else:
                    M[k, l] = P[3 + k, 3 + l]
        for i in range(3):
            for l in range(3):
                EM[i, l] = E[i, 0] * M[0, l] + E[i, 1] * M[1, l] + E[i, 2] * M[2, l]
        r0 = 0 if blk < 2 else 3
        c0 = 0 if blk == 0 else 3
        for i in range(3):
            for j in range(3):
                Pn[r0 + i, c0 + j] += EM[i, 0] * E[j, 0] + EM[i, 1] * E[j, 1] + EM[i, 2] * E[j, 2]
    p0, p1, p2 = x[0] - h * x[3], x[1] - h * x[4], x[2] - h * x[5]
    v0, v1, v2 = x[3], x[4], x[5]
    for i in range(3):
        x[i] = (E[i, 0] * p0 + E[i, 1] * p1 + E[i, 2] * p2
                - (G[i, 0] * v_r[0] + G[i, 1] * v_r[1] + G[i, 2] * v_r[2]))
    for i in range(3):
        x[3 + i] = E[i, 0] * v0 + E[i, 1] * v1 + E[i, 2] * v2
    for i in range(6):
        for j in range(i, 6):
            # diagonal blocks symmetrised; the off-diagonal block from its upper copy
            m = 0.5 * (Pn[i, j] + Pn[j, i]) if (i < 3) == (j < 3) else Pn[i, j]
            P[i, j] = m
            P[j, i] = m


# ---------------------------------------------------------------------------------------
# Measurement updates
# ---------------------------------------------------------------------------------------

@njit
def fix_covariance(p, mount, dir_cov, sigma_rho):
    """R (3x3) of the fix e of eq. (24) for a transponder at ``p`` (body frame): to first
    order in the noise, ρ_a² Pd C_d Pd + σ_ρ² d_a d_aᵀ, with d_a, ρ_a the direction and range
    from the array centre (``mount``), Pd = I - d_a d_aᵀ, C_d (``dir_cov``) the covariance of
    the unnormalised direction G Δ of eq. (4) (sensors.direction_covariance) and σ_ρ the
    range's standard deviation (m). For an isotropic C_d = σ_d² I this is
    ρ² σ_d² (I - d dᵀ) + σ_ρ² d dᵀ."""
    ea0, ea1, ea2 = p[0] - mount[0], p[1] - mount[1], p[2] - mount[2]
    rho = np.sqrt(ea0 * ea0 + ea1 * ea1 + ea2 * ea2)
    d = np.empty(3)
    d[0], d[1], d[2] = ea0 / rho, ea1 / rho, ea2 / rho
    Pd = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Pd[i, j] = (1.0 if i == j else 0.0) - d[i] * d[j]
    CP = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            CP[i, j] = dir_cov[i, 0] * Pd[0, j] + dir_cov[i, 1] * Pd[1, j] + dir_cov[i, 2] * Pd[2, j]
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            s = Pd[i, 0] * CP[0, j] + Pd[i, 1] * CP[1, j] + Pd[i, 2] * CP[2, j]
            R[i, j] = rho * rho * s + sigma_rho * sigma_rho * d[i] * d[j]
    for i in range(3):
        for j in range(i + 1, 3):
            m = 0.5 * (R[i, j] + R[j, i])
            R[i, j] = m
            R[j, i] = m
    return R


@njit
def _inv3(S):
    """Inverse of a symmetric positive-definite 3x3 (cofactors); (inverse, det)."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, k = S[2, 0], S[2, 1], S[2, 2]
    A = e * k - f * h
    B = -(d * k - f * g)
    C = d * h - e * g
    det = a * A + b * B + c * C
    inv = np.empty((3, 3))
    inv[0, 0] = A / det
    inv[0, 1] = -(b * k - c * h) / det
    inv[0, 2] = (b * f - c * e) / det
    inv[1, 0] = B / det
    inv[1, 1] = (a * k - c * g) / det
    inv[1, 2] = -(a * f - c * d) / det
    inv[2, 0] = C / det
    inv[2, 1] = -(a * h - b * g) / det
    inv[2, 2] = (a * e - b * d) / det
    return inv, det


@njit
def _gate_decision(nis, gate, max_rejections, status):
    """Accept unless ``gate`` > 0 and NIS > gate; after ``max_rejections`` (> 0) consecutive
    rejections the next fix is accepted (re-acquisition). Counts in ``status``."""
    reject = gate > 0.0 and not (nis <= gate)
    if reject and max_rejections > 0 and status[S_CONSECUTIVE] >= max_rejections:
        reject = False
    if reject:
        status[S_REJECTED] += 1.0
        status[S_CONSECUTIVE] += 1.0
        return False
    status[S_ACCEPTED] += 1.0
    status[S_CONSECUTIVE] = 0.0
    return True


@njit
def update_fix_R(x, P, e, R, gate, max_rejections, status):
    """Loose update with a given R (3x3): y = e = p + v, v ~ N(0, R); H = [I 0], linear.
    ν = e - p̂, S = P_pp + R, NIS = νᵀ S⁻¹ ν (χ²(3) if the filter is consistent). Rejected
    (x, P untouched) when ``gate`` > 0 and NIS > gate. In place; returns (accepted, NIS)."""
    nu = np.empty(3)
    for i in range(3):
        nu[i] = e[i] - x[i]
    return _update_p(x, P, nu, R, 0.0, 3.0, gate, max_rejections, status)


@njit
def update_fix(x, P, e, mount, dir_cov, sigma_rho, gate, max_rejections, status):
    """Loose update (the ``kalman`` filter) with R = fix_covariance at the prior p̂: the fix's
    own noise from the array geometry and the TOA and range noise. Returns (accepted, NIS)."""
    R = fix_covariance(x[0:3], mount, dir_cov, sigma_rho)
    return update_fix_R(x, P, e, R, gate, max_rejections, status)


@njit
def toa_jacobian(e_a, usbl):
    """∂t_i/∂e_a (N x 3) of the array's measurement model (usbl.times_into): plane-wave
    t_i = -dᵀ r_i / V_S gives -(r_i - d dᵀ r_i)/(ρ V_S); spherical t_i = |e_a - r_i|/V_S gives
    (e_a - r_i)ᵀ/(|e_a - r_i| V_S)."""
    r = usbl.receivers
    n = r.shape[0]
    c = usbl.sound_speed
    J = np.empty((n, 3))
    rho = np.sqrt(e_a[0] * e_a[0] + e_a[1] * e_a[1] + e_a[2] * e_a[2])
    if usbl.model == 0:  # plane-wave
        d0, d1, d2 = e_a[0] / rho, e_a[1] / rho, e_a[2] / rho
        for i in range(n):
            dr = d0 * r[i, 0] + d1 * r[i, 1] + d2 * r[i, 2]
            J[i, 0] = -(r[i, 0] - d0 * dr) / (rho * c)
            J[i, 1] = -(r[i, 1] - d1 * dr) / (rho * c)
            J[i, 2] = -(r[i, 2] - d2 * dr) / (rho * c)
    else:
        for i in range(n):
            g0, g1, g2 = e_a[0] - r[i, 0], e_a[1] - r[i, 1], e_a[2] - r[i, 2]
            gn = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            J[i, 0] = g0 / (gn * c)
            J[i, 1] = g1 / (gn * c)
            J[i, 2] = g2 / (gn * c)
    return J


@njit
def update_tight(x, P, times, rho_a, usbl, sigma_toa, sigma_rho, gate, max_rejections,
                 status):
    """Tight update (the ``tight`` filter): the receivers' measured times of arrival t (N,
    s; any common offset cancels, as in every TDOA) and the measured range from the array
    centre ρ_a (m), through the array's own model h(p) (usbl.times_into, the Jacobian
    ``toa_jacobian``), linearised at the prior (an EKF). ``usbl``: the UsblArrays of the
    array the estimator assumes.

    With r = t - h(p̂⁻) and Π = I - 1 1ᵀ/N (the TDOA's view of the times), the
    measurement's information on δp = p - p̂⁻ is A = Jᵀ Π J / σ_t² + d dᵀ / σ_ρ² and its
    least-squares estimate δp_LS = A⁻¹ b, b = Jᵀ Π r / σ_t² + d (ρ_a - ρ̂⁻) / σ_ρ²: for the
    linearised model this is a sufficient statistic, so the update with the 3-vector
    y = p̂⁻ + δp_LS and R = A⁻¹ equals the update with all N-1 TDOA and the range (N scalar
    updates in sequence; O(N) work here). The joint NIS, χ²(N) if consistent, is
    δp_LSᵀ (P_pp + A⁻¹)⁻¹ δp_LS (3 dof) plus the fit's residual rᵀ Π r / σ_t² +
    (ρ_a - ρ̂⁻)²/σ_ρ² - bᵀ A⁻¹ b (N-3 dof). In place; rejected (x, P untouched) when
    ``gate`` > 0 and NIS > gate. Returns (accepted, NIS)."""
    m = usbl.mount
    e_a = (x[0] - m[0], x[1] - m[1], x[2] - m[2])
    n = times.shape[0]
    res = np.empty(n)
    times_into(e_a, usbl, res)
    mean = 0.0
    for i in range(n):
        res[i] = times[i] - res[i]
        mean += res[i]
    mean /= n
    J = toa_jacobian(e_a, usbl)
    j0 = 0.0
    j1 = 0.0
    j2 = 0.0
    for i in range(n):
        res[i] -= mean
        j0 += J[i, 0]
        j1 += J[i, 1]
        j2 += J[i, 2]
    j0 /= n
    j1 /= n
    j2 /= n
    A = np.zeros((3, 3))
    bv = np.zeros(3)
    rr = 0.0
    w = 1.0 / (sigma_toa * sigma_toa)
    for i in range(n):
        g = (J[i, 0] - j0, J[i, 1] - j1, J[i, 2] - j2)  # Π J, row i
        for a in range(3):
            bv[a] += w * g[a] * res[i]
            for c in range(3):
                A[a, c] += w * g[a] * g[c]
        rr += w * res[i] * res[i]
    rho_p = np.sqrt(e_a[0] * e_a[0] + e_a[1] * e_a[1] + e_a[2] * e_a[2])
    d = (e_a[0] / rho_p, e_a[1] / rho_p, e_a[2] / rho_p)
    wr = 1.0 / (sigma_rho * sigma_rho)
    nr = rho_a - rho_p
    for a in range(3):
        bv[a] += wr * d[a] * nr
        for c in range(3):
            A[a, c] += wr * d[a] * d[c]
    rr += wr * nr * nr
    Ri, _ = _inv3(A)  # R of the equivalent 3-vector measurement
    nu = np.empty(3)
    for a in range(3):
        nu[a] = Ri[a, 0] * bv[0] + Ri[a, 1] * bv[1] + Ri[a, 2] * bv[2]
    residual = rr - (bv[0] * nu[0] + bv[1] * nu[1] + bv[2] * nu[2])
    return _update_p(x, P, nu, Ri, residual, float(n), gate, max_rejections, status)


@njit
def _update_p(x, P, nu, R, extra_nis, dof, gate, max_rejections, status):
    """The Kalman update for an innovation ``nu`` of p (H = [I 0]) with noise R: S = P_pp
    + R, NIS = νᵀ S⁻¹ ν + ``extra_nis``, gated; K = P Hᵀ S⁻¹, x += K ν, P -= K H P."""
    S = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            S[i, j] = P[i, j] + R[i, j]
    Si, _ = _inv3(S)
    nis = extra_nis
    for i in range(3):
        for j in range(3):
            nis += nu[i] * Si[i, j] * nu[j]
    status[S_LAST_NIS] = nis
    status[S_LAST_DOF] = dof
    if not _gate_decision(nis, gate, max_rejections, status):
        return False, nis
    K = np.empty((6, 3))
    for i in range(6):
        for j in range(3):
            K[i, j] = P[i, 0] * Si[0, j] + P[i, 1] * Si[1, j] + P[i, 2] * Si[2, j]
    for i in range(6):
        x[i] += K[i, 0] * nu[0] + K[i, 1] * nu[1] + K[i, 2] * nu[2]
    Pn = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            Pn[i, j] = P[i, j] - (K[i, 0] * P[0, j] + K[i, 1] * P[1, j] + K[i, 2] * P[2, j])
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])
    return True, nis


# ---------------------------------------------------------------------------------------
# What the law and the stop rule read
# ---------------------------------------------------------------------------------------

@njit
def range_sigma(x, P):
    """(ρ̂, σ_ρ): the filtered range |p̂| and its standard deviation to first order,
    σ_ρ = sqrt(d̂ᵀ P_pp d̂), d̂ = p̂/|p̂| (the linearisation of |p| at p̂). At p̂ = 0 (no
    direction): sqrt(trace P_pp), the largest a direction could give."""
    rho = np.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    if rho == 0.0:
        return 0.0, np.sqrt(max(P[0, 0] + P[1, 1] + P[2, 2], 0.0))
    d0, d1, d2 = x[0] / rho, x[1] / rho, x[2] / rho
    v = (d0 * (P[0, 0] * d0 + P[0, 1] * d1 + P[0, 2] * d2)
         + d1 * (P[1, 0] * d0 + P[1, 1] * d1 + P[1, 2] * d2)
         + d2 * (P[2, 0] * d0 + P[2, 1] * d1 + P[2, 2] * d2))
    return rho, np.sqrt(max(v, 0.0))


@njit
def stop_decision(x, P, stop_radius, k_sigma):
    """The filtered stop rule: True when ρ̂ + k σ_ρ < stop radius (range_sigma)."""
    rho, sig = range_sigma(x, P)
    return rho + k_sigma * sig < stop_radius


@njit
def nees(x, P, x_true):
    """(x̂ - x)ᵀ P⁻¹ (x̂ - x) (χ²(6) if consistent), by a Cholesky factor of P."""
    L = np.zeros((6, 6))
    for j in range(6):
        s = P[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, 6):
            s = P[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(6)
    for i in range(6):
        s = x[i] - x_true[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    return y[0] * y[0] + y[1] * y[1] + y[2] * y[2] + y[3] * y[3] + y[4] * y[4] + y[5] * y[5]


# ---------------------------------------------------------------------------------------
# Late fixes: a ring buffer of (t, inputs, x, P), rewound and replayed
# ---------------------------------------------------------------------------------------

def new_ring(capacity):
    """Empty ring-buffer arrays: (ring_t (K,), ring_u (K, 7) [v_r, ω, dt], ring_x (K, 6),
    ring_P (K, 6, 6), meta int64 [start, count]). Slot k holds the state at t_k (after any
    update at t_k) and the inputs held over [t_k, t_k + dt_k]."""
    if int(capacity) < 2:
        raise ValueError(f"capacity: must be >= 2 slots, got {capacity!r}; e.g. 64")
    K = int(capacity)
    return (np.zeros(K), np.zeros((K, N_INPUT)), np.zeros((K, 6)), np.zeros((K, 6, 6)),
            np.zeros(2, dtype=np.int64))


@njit
def _slot(meta, k, K):
    return (meta[0] + k) % K


@njit
def ring_push(ring_t, ring_u, ring_x, ring_P, meta, t, v_r, omega, dt, x, P):
    """Record the state at ``t`` and the inputs about to be held over ``dt``; call it just
    before ``predict(x, P, v_r, omega, dt, ...)``. A full ring drops its oldest slot."""
    K = ring_t.shape[0]
    if meta[1] == K:
        meta[0] = (meta[0] + 1) % K
        meta[1] -= 1
    s = _slot(meta, meta[1], K)
    ring_t[s] = t
    for i in range(3):
        ring_u[s, i] = v_r[i]
        ring_u[s, 3 + i] = omega[i]
    ring_u[s, 6] = dt
    for i in range(6):
        ring_x[s, i] = x[i]
        for j in range(6):
            ring_P[s, i, j] = P[i, j]
    meta[1] += 1


@njit
def ring_rewind(ring_t, ring_u, ring_x, ring_P, meta, t_m, x, P, q_v, q_w, q_c):
    """Bring x and P back to the instant ``t_m`` of a late fix: from the slot j with
    t_j <= t_m < t_j + dt_j, predicted over t_m - t_j with slot j's inputs. Slot j is split
    at t_m (its dt shortened, a new slot from t_m with the rest of the step), so that a
    second fix inside the same step finds the first one's update. Returns the logical index
    of the slot that starts at t_m (give it to ``ring_replay`` after the update), or -1 if
    t_m is not inside the buffered steps (older than the oldest slot, or not in the past).
    x and P are overwritten only on success."""
    K = ring_t.shape[0]
    n = meta[1]
    j = -1
    for k in range(n - 1, -1, -1):
        s = _slot(meta, k, K)
        if ring_t[s] <= t_m:
            if t_m < ring_t[s] + ring_u[s, 6]:
                j = k
            break
    if j < 0:
        return -1
    s = _slot(meta, j, K)
    for i in range(6):
        x[i] = ring_x[s, i]
        for c in range(6):
            P[i, c] = ring_P[s, i, c]
    tau = t_m - ring_t[s]
    if tau <= 0.0:
        return j
    v_r = ring_u[s, 0:3].copy()
    om = ring_u[s, 3:6].copy()
    dt = ring_u[s, 6]
    predict(x, P, v_r, om, tau, q_v, q_w, q_c)
    ring_u[s, 6] = tau
    if n == K:  # full: drop the oldest slot to make room
        meta[0] = (meta[0] + 1) % K
        meta[1] -= 1
        n -= 1
        j -= 1
    # shift slots j+1 .. n-1 up by one (newest first), then write slot j+1
    for k in range(n - 1, j, -1):
        a = _slot(meta, k, K)
        b = _slot(meta, k + 1, K)
        ring_t[b] = ring_t[a]
        for i in range(N_INPUT):
            ring_u[b, i] = ring_u[a, i]
        for i in range(6):
            ring_x[b, i] = ring_x[a, i]
            for c in range(6):
                ring_P[b, i, c] = ring_P[a, i, c]
    b = _slot(meta, j + 1, K)
    ring_t[b] = t_m
    for i in range(3):
        ring_u[b, i] = v_r[i]
        ring_u[b, 3 + i] = om[i]
    ring_u[b, 6] = dt - tau
    meta[1] += 1
    return j + 1


@njit
def ring_replay(ring_t, ring_u, ring_x, ring_P, meta, start, x, P, q_v, q_w, q_c):
    """From the (updated) x, P at the start of logical slot ``start``: store them there and
    predict through every later slot with its stored inputs, storing each new state; x and P
    end at the present (the end of the newest slot's step)."""
    K = ring_t.shape[0]
    v_r = np.empty(3)
    om = np.empty(3)
    for k in range(start, meta[1]):
        s = _slot(meta, k, K)
        for i in range(6):
            ring_x[s, i] = x[i]
            for c in range(6):
                ring_P[s, i, c] = P[i, c]
        for i in range(3):
            v_r[i] = ring_u[s, i]
            om[i] = ring_u[s, 3 + i]
        predict(x, P, v_r, om, ring_u[s, 6], q_v, q_w, q_c)


# ---------------------------------------------------------------------------------------
# Whole tracks (offline, tests, replays): the filter over logged inputs and measurements
# ---------------------------------------------------------------------------------------

@njit
def run_fix_track(x0, P0, U, have_fix, E, mount, dir_cov, sigma_rho, q_v, q_w, q_c, gate,
                  max_rejections):
    """The loose filter over K steps: at instant k (k = 0..K) the fix E[k] if have_fix[k],
    then (k < K) a prediction with U[k] = [v_r, ω, dt]. Returns (X (K+1, 6), Ps (K+1, 6, 6)
    after each instant's update, NIS (K+1; nan without a fix), status)."""
    K = U.shape[0]
    x = x0.copy()
    P = P0.copy()
    status = np.zeros(N_STATUS)
    X = np.empty((K + 1, 6))
    Ps = np.empty((K + 1, 6, 6))
    NIS = np.full(K + 1, np.nan)
    for k in range(K + 1):
        if have_fix[k]:
            _, nis = update_fix(x, P, E[k], mount, dir_cov, sigma_rho, gate, max_rejections,
                                status)
            NIS[k] = nis
        X[k] = x
        Ps[k] = P
        if k < K:
            predict(x, P, U[k, 0:3], U[k, 3:6], U[k, 6], q_v, q_w, q_c)
    return X, Ps, NIS, status


@njit
def run_tight_track(x0, P0, U, have_fix, T, RHO, usbl, sigma_toa, sigma_rho, q_v, q_w, q_c,
                    gate, max_rejections):
    """``run_fix_track`` for the tight filter: times of arrival T (K+1, N) and ranges from
    the array centre RHO (K+1)."""
    K = U.shape[0]
    x = x0.copy()
    P = P0.copy()
    status = np.zeros(N_STATUS)
    X = np.empty((K + 1, 6))
    Ps = np.empty((K + 1, 6, 6))
    NIS = np.full(K + 1, np.nan)
    for k in range(K + 1):
        if have_fix[k]:
            _, nis = update_tight(x, P, T[k], RHO[k], usbl, sigma_toa, sigma_rho, gate,
                                  max_rejections, status)
            NIS[k] = nis
        X[k] = x
        Ps[k] = P
        if k < K:
            predict(x, P, U[k, 0:3], U[k, 3:6], U[k, 6], q_v, q_w, q_c)
    return X, Ps, NIS, status


# ---------------------------------------------------------------------------------------
# Python side: χ² quantiles (no SciPy at run time), settings, the wrapper class
# ---------------------------------------------------------------------------------------

def _gammainc_lower(a, x):
    """The regularised lower incomplete gamma P(a, x): its series for x < a + 1, else
    1 - the continued fraction of Q(a, x) (modified Lentz)."""
    if x <= 0.0:
        return 0.0
    lg = math.lgamma(a)
    if x < a + 1.0:
        term = 1.0 / a
        total = term
        ap = a
        for _ in range(10000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return total * math.exp(-x + a * math.log(x) - lg)
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return 1.0 - math.exp(-x + a * math.log(x) - lg) * h


def chi2_cdf(x, dof):
    """P(χ²(dof) <= x)."""
    return _gammainc_lower(0.5 * dof, 0.5 * x)


def chi2_quantile(prob, dof):
    """The ``prob`` quantile of χ²(dof): Newton's method on chi2_cdf from the
    Wilson-Hilferty guess, kept inside a bisection bracket (to 1e-13 relative)."""
    if not 0.0 < prob < 1.0:
        raise ValueError(f"prob: must be in (0, 1), got {prob!r}; e.g. 0.999")
    if not dof > 0:
        raise ValueError(f"dof: must be > 0, got {dof!r}")
    k = float(dof)
    lo, hi = 0.0, max(1.0, 2.0 * k)
    while chi2_cdf(hi, k) < prob:
        lo, hi = hi, 2.0 * hi
    z = math.sqrt(2.0) * _erfinv(2.0 * prob - 1.0)
    x = k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3
    if not lo < x < hi:
        x = 0.5 * (lo + hi)
    half = 0.5 * k
    for _ in range(200):
        f = chi2_cdf(x, k) - prob
        if f < 0.0:
            lo = x
        else:
            hi = x
        pdf = math.exp((half - 1.0) * math.log(x) - 0.5 * x - half * math.log(2.0)
                       - math.lgamma(half))
        step = f / pdf if pdf > 0.0 else 0.0
        xn = x - step
        if not lo < xn < hi:
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= 1e-13 * x or hi - lo <= 1e-13 * hi:
            return xn
        x = xn
    return x


def _erfinv(y):
    """erf⁻¹(y) for |y| < 1: a bracketed Newton iteration on math.erf (a starting value
    only: chi2_quantile refines its own result)."""
    x = 0.0
    for _ in range(100):
        err = math.erf(x) - y
        if abs(err) < 1e-15:
            break
        x -= err / (2.0 / math.sqrt(math.pi) * math.exp(-x * x))
        x = max(min(x, 6.0), -6.0)
    return x


def chi2_mean_interval(dof, n_samples, level=0.95):
    """The two-sided ``level`` interval of the mean of ``n_samples`` independent χ²(dof):
    [q((1 - level)/2, n dof), q((1 + level)/2, n dof)] / n (Bar-Shalom's NEES/NIS test)."""
    n = int(n_samples)
    a = 0.5 * (1.0 - level)
    return (chi2_quantile(a, n * dof) / n, chi2_quantile(1.0 - a, n * dof) / n)


def _positive(name, value, example):
    v = float(value)
    if not (np.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}; e.g. {example}")
    return v


def _nonneg(name, value, example):
    v = float(value)
    if not (np.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}; e.g. {example}")
    return v


@dataclass(frozen=True, eq=False)
class NavigationSettings:
    """The filter's noise model (SI units). Process: DVL and gyro noise per sample
    (``dvl_sigma`` m/s, ``gyro_sigma`` rad/s) at ``sample_period`` s, a current random walk
    (``current_walk``, m/s/√s; 0: the current constant in NED). Measurement: each receiver's
    TOA noise (``toa_sigma``, s) and the range's (``range_sigma``, m)."""

    mode: str
    dvl_sigma: float
    gyro_sigma: float
    sample_period: float
    toa_sigma: float
    range_sigma: float
    current_walk: float = 0.0
    gate_probability: float = 0.0  # χ² gate on the filter's own S; 0: no gate
    max_rejections: int = 0  # accept after this many consecutive rejections; 0: never
    ring_capacity: int = 64  # past steps kept for late fixes

    def __post_init__(self):
        if self.mode not in ("kalman", "tight"):
            raise ValueError(f"mode: must be \"kalman\" or \"tight\", got {self.mode!r}")
        _nonneg("dvl_sigma", self.dvl_sigma, 0.01)
        _nonneg("gyro_sigma", self.gyro_sigma, 0.0017)
        _positive("sample_period", self.sample_period, 0.1)
        _positive("toa_sigma", self.toa_sigma, 1e-6)
        _positive("range_sigma", self.range_sigma, 1.5)
        _nonneg("current_walk", self.current_walk, 0.0)
        if not (self.gate_probability == 0.0 or 0.0 < self.gate_probability < 1.0):
            raise ValueError(f"gate_probability: must be 0 (no gate) or in (0, 1), got "
                             f"{self.gate_probability!r}; e.g. 0.999")
        if int(self.max_rejections) < 0:
            raise ValueError(f"max_rejections: must be >= 0, got {self.max_rejections!r}")
        if self.dvl_sigma == 0.0 and self.current_walk == 0.0:
            raise ValueError("dvl_sigma: the process noise must not vanish (dvl_sigma and "
                             "current_walk both 0); give the DVL's noise, e.g. 0.01 m/s")

    @property
    def psd(self):
        """(q_v, q_w, q_c): the process noise's spectral densities."""
        T = self.sample_period
        return (self.dvl_sigma ** 2 * T, self.gyro_sigma ** 2 * T, self.current_walk ** 2)

    @classmethod
    def from_sensors(cls, mode, realism, array, control_period, **overrides):
        """Defaults from a scenario's sensor settings (its Realism: dvl_sigma, gyro_sigma,
        toa_sigma, range_time_sigma) and array (range σ = V_S × range_time_sigma): the
        filter assumes the noise the scenario draws. Any field may be overridden."""
        kw = dict(mode=mode, dvl_sigma=realism.dvl_sigma, gyro_sigma=realism.gyro_sigma,
                  sample_period=control_period, toa_sigma=realism.toa_sigma,
                  range_sigma=array.sound_speed_mps * realism.range_time_sigma)
        kw.update(overrides)
        return cls(**kw)


def _vector3(name, v):
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be 3 finite numbers (body frame, SI units), got {v!r}")
    return np.ascontiguousarray(a)


def initial_covariance(e, array, toa_sigma, range_sigma, current_sigma):
    """P0 for a filter started on a first fix e (body frame): the fix's own covariance
    (fix_covariance with the array's C_d) on p, ``current_sigma``² I (m/s) on v_c."""
    from ..sensing.sensors import direction_covariance
    _positive("current_sigma", current_sigma, 0.5)
    P0 = np.zeros((6, 6))
    P0[:3, :3] = fix_covariance(_vector3("e", e), np.asarray(array.mount_m, float),
                                np.ascontiguousarray(direction_covariance(array, toa_sigma)),
                                float(range_sigma))
    P0[3:, 3:] = current_sigma ** 2 * np.eye(3)
    return P0


class NavigationFilter:
    """The filter as an object: ``predict`` with each held sample of (v_r, ω), ``update``
    with a fix (``kalman``: e, body frame; ``tight``: times of arrival and range), possibly
    late (``t`` in the past: applied at its own time from the ring buffer and brought
    forward). ``x``, ``P`` and ``status`` are the arrays the compiled functions use."""

    def __init__(self, settings, array, x0, P0, t0=0.0):
        from ..sensing.sensors import direction_covariance
        self.settings = settings
        self.array = array
        self.usbl = array.arrays()
        self.mount = np.array(array.mount_m, dtype=float)
        self.dir_cov = np.ascontiguousarray(direction_covariance(array, settings.toa_sigma))
        x0 = np.array(x0, dtype=float)
        P0 = np.array(P0, dtype=float)
        if x0.shape != (6,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0: must be 6 finite numbers [p (m), v_c (m/s)], got {x0!r}")
        if P0.shape != (6, 6) or not np.all(np.isfinite(P0)) or not np.allclose(P0, P0.T):
            raise ValueError("P0: must be a finite symmetric 6x6 matrix")
        if np.linalg.eigvalsh(P0).min() <= 0.0:
            raise ValueError("P0: must be positive definite, e.g. diag([25]*3 + [0.25]*3)")
        self.x = x0
        self.P = P0
        self.t = float(t0)
        self.status = new_status()
        self.ring = new_ring(settings.ring_capacity)
        dof = 3 if settings.mode == "kalman" else array.n_receivers
        self.gate = (chi2_quantile(settings.gate_probability, dof)
                     if settings.gate_probability > 0 else 0.0)
        self.q = settings.psd

    def predict(self, v_r, omega, dt):
        """Hold v_r (m/s) and ω (rad/s) over ``dt`` s: record the step, then predict."""
        v_r = _vector3("v_r", v_r)
        omega = _vector3("omega", omega)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite number of seconds > 0, got {dt!r}; e.g. 0.1")
        ring_push(*self.ring, self.t, v_r, omega, float(dt), self.x, self.P)
        predict(self.x, self.P, v_r, omega, float(dt), *self.q)
        self.t += float(dt)

    def _apply(self, measurement):
        s = self.settings
        if s.mode == "kalman":
            e = _vector3("e", measurement)
            return update_fix(self.x, self.P, e, self.mount, self.dir_cov, s.range_sigma,
                              self.gate, s.max_rejections, self.status)
        times, rho_a = measurement
        times = np.asarray(times, dtype=float)
        if times.shape != (self.array.n_receivers,) or not np.all(np.isfinite(times)):
            raise ValueError(f"times: must be {self.array.n_receivers} finite times of arrival "
                             f"(s), got shape {times.shape}")
        return update_tight(self.x, self.P, times, float(rho_a), self.usbl, s.toa_sigma,
                            s.range_sigma, self.gate, s.max_rejections, self.status)

    def update(self, measurement, t=None):
        """A fix taken at ``t`` (default: now). ``kalman``: e (3, body frame, eq. 24);
        ``tight``: (times (N,) s, range from the array centre (m)). A fix older than now is
        applied at its own time from the ring buffer and the state brought forward; one
        older than the last applied fix or than the ring is refused (counted in
        status[S_REFUSED]). Returns (accepted, NIS); NIS nan if refused."""
        if t is None or t >= self.t - 1e-12 * max(1.0, abs(self.t)):
            if t is not None and t < self.status[S_T_LAST]:
                self.status[S_REFUSED] += 1
                return False, float("nan")
            out = self._apply(measurement)
            self.status[S_T_LAST] = self.t
            return out
        t = float(t)
        if t < self.status[S_T_LAST]:
            self.status[S_REFUSED] += 1
            return False, float("nan")
        x, P = self.x.copy(), self.P.copy()
        k = ring_rewind(*self.ring, t, x, P, *self.q)
        if k < 0:
            self.status[S_REFUSED] += 1
            return False, float("nan")
        out = self._apply_to(x, P, measurement)
        ring_replay(*self.ring, k, x, P, *self.q)
        self.x[:] = x
        self.P[:] = P
        self.status[S_T_LAST] = t
        self.status[S_LATE] += 1
        return out

    def _apply_to(self, x, P, measurement):
        keep_x, keep_P = self.x, self.P
        self.x, self.P = x, P
        try:
            return self._apply(measurement)
        finally:
            self.x, self.P = keep_x, keep_P

    def range_sigma(self):
        """(ρ̂, σ_ρ) of the current state (``range_sigma``)."""
        return range_sigma(self.x, self.P)

    def stop(self, stop_radius, k_sigma=2.0):
        """The filtered stop rule ρ̂ + k σ_ρ < stop radius."""
        if not (np.isfinite(k_sigma) and k_sigma >= 0):
            raise ValueError(f"k_sigma: must be >= 0, got {k_sigma!r}; e.g. 2")
        return bool(stop_decision(self.x, self.P, float(stop_radius), float(k_sigma)))

    def nees(self, x_true):
        return nees(self.x, self.P, np.asarray(x_true, dtype=float))
