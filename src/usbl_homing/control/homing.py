"""The homing law as a dynamical system: Section IV, eqs. (6)-(13), and Section V-A,
eqs. (20)-(22) with the induced rotation ω_l of Appendix H, generalised to a current that
varies in NED (docs/theory-currents.md, (H7)-(H11)): the law takes the current's first and
second NED derivatives, and with them follows Appendix E exactly for any C² known current.

One law serves both sections: with a zero current, v_r^O = V_d d, R_e [1,0,0]ᵀ = d (eq. 6),
ω_l = v × d / ρ (eq. 5) and (21)-(22) reduce to (11)-(13); with a constant current, ω_l is (78).

Internal state: the free direction ``d2`` (after eq. 7), propagated by ḋ2 = S(ω_g) d2, and the
quaternion ``q_ref`` that fixes the sign of the error quaternion (Remark 1): of q and -q we take
the one nearer the previous value, starting from q0 >= 0 at t0. In continuous mode the
previous value is the one at the start of the integration step; a step of the integrator turns
R_e by far less than 90°, so the pick is the continuous branch of q(t).
"""

from collections import namedtuple

import numpy as np

from ..core.jit import njit, njit_internal
from ..model.vehicle import eq2_terms_of
from ..core import geometry as G
from ..core.geometry import (axpy, cross_arr, dot, matvec, minimal_rotation, norm, quat_continuous,
                             quat_of_frame)

# k1 (1/s), K2 (3x3, 1/s), K3 (3x3, 1/s), V_d (m/s), and the largest estimated current speed
# the law accepts, as a fraction of V_d (the estimate guard of Section V-C; ``guard_current``).
GainArrays = namedtuple("GainArrays", ["k1", "K2", "K3", "Vd", "current_limit"])


def gain_arrays(gains):
    """The GainArrays of a scenario's gains (``scenario.Gains``)."""
    return GainArrays(k1=float(gains.k1), K2=np.ascontiguousarray(gains.K2, dtype=float),
                      K3=np.ascontiguousarray(gains.K3, dtype=float),
                      Vd=float(gains.desired_speed), current_limit=float(gains.current_limit))


@njit
def frame_E(d):
    """Rotation from {E} to {B} (Section V-A): x along d, y along i_x × d, z along
    d × (i_x × d); I for d = i_x and diag(-1, 1, -1) for d = -i_x."""
    ix = np.array([1.0, 0.0, 0.0])
    y = cross_arr(ix, d)
    ny = norm(y)
    R = np.zeros((3, 3))
    if ny == 0.0:
        if d[0] > 0.0:
            return np.eye(3)
        R[0, 0] = -1.0
        R[1, 1] = 1.0
        R[2, 2] = -1.0
        return R
    y = y / ny
    z = cross_arr(d, y)
    z = z / norm(z)
    for i in range(3):
        R[i, 0] = d[i]
        R[i, 1] = y[i]
        R[i, 2] = z[i]
    return R


@njit
def reference_velocity_frame_E(d, v_c, Vd):
    """v_r^O built as Section V-A builds it: in {E}, the lateral components cancel the
    current's (eq. after 19) and the first is the positive root (Appendix G)."""
    E = frame_E(d)
    c = np.empty(3)
    for i in range(3):
        c[i] = E[0, i] * v_c[0] + E[1, i] * v_c[1] + E[2, i] * v_c[2]
    Ev = np.empty(3)
    Ev[1] = -c[1]
    Ev[2] = -c[2]
    Ev[0] = np.sqrt(Vd * Vd - c[1] * c[1] - c[2] * c[2])
    return matvec(E, Ev)


@njit
def _reference_velocity(d, v_c, Vd):
    """Tuple form of ``reference_velocity``: (v_r^O, s, v_c⊥)."""
    c_perp = axpy(-G.dot(d, v_c), d, v_c)
    s = np.sqrt(Vd * Vd - G.dot(c_perp, c_perp))
    return G.sub(G.scale(s, d), c_perp), s, c_perp


@njit
def reference_velocity(d, v_c, Vd):
    """v_r^O = s d - v_c⊥, with v_c⊥ = v_c - (dᵀv_c) d and s = sqrt(V_d² - |v_c⊥|²): the same
    vector as ``reference_velocity_frame_E`` (|v_r^O| = V_d, v_r^O + v_c ∥ d, Appendix G),
    written without {E}, whose axes are ill-conditioned near d = i_x where the vehicle ends.
    Returns (v_r^O, s, v_c⊥)."""
    vro, s, c_perp = _reference_velocity(G.tup(d), G.tup(v_c), Vd)
    return G.arr(vro), s, G.arr(c_perp)


@njit
def _guard_current(v_c, c_rate, c_accel, Vd, limit):
    """Tuple form of ``guard_current``, also scaling the second rate (approximately: the
    guarded law is not exact anyway). Returns (v_c, c_rate, c_accel, guarded)."""
    n = G.norm(v_c)
    cap = limit * Vd
    if n <= cap:
        return v_c, c_rate, c_accel, False
    u = G.scale(1.0 / n, v_c)
    k = cap / n
    return (G.scale(cap, u), G.scale(k, axpy(-G.dot(u, c_rate), u, c_rate)),
            G.scale(k, axpy(-G.dot(u, c_accel), u, c_accel)), True)


@njit
def guard_current(v_c, c_rate, Vd, limit):
    """The estimate guard (Section V-C, eq. 27): the law needs |v_c| < V_d (Appendix G); an
    estimate with |v̂_c| > limit V_d is scaled back onto that sphere, and its rate keeps only
    the part tangent to it, scaled alike (the rate of the scaled vector). Returns
    (v_c used, its rate, guarded). Rates as the law takes them: see ``law_core``."""
    a, b, _, g = _guard_current(G.tup(v_c), G.tup(c_rate), (0.0, 0.0, 0.0), Vd, limit)
    return G.arr(a), G.arr(b), g


@njit
def initial_free_direction(d0, R, level):
    """d20, a unit vector orthogonal to d(t0) (after eq. 7), body frame.

    ``level``: the horizontal direction to starboard of d(t0), R ᵀ(k × R d0)/|·| with k the
    NED down axis, so that the vehicle ends wings-level and needs no steady roll torque
    against its righting moment (R: attitude at t0). Otherwise, or when d(t0) is vertical,
    R0 [0, 1, 0]ᵀ with R0 the smallest rotation taking i_x to d(t0)."""
    if level:
        d_ned = matvec(R, d0)
        y = cross_arr(np.array([0.0, 0.0, 1.0]), d_ned)
        n = norm(y)
        if n > 1e-6:
            out = np.empty(3)
            for i in range(3):
                out[i] = (R[0, i] * y[0] + R[1, i] * y[1] + R[2, i] * y[2]) / n
            return out
    R0 = minimal_rotation(np.array([1.0, 0.0, 0.0]), d0)
    return R0[:, 1].copy()


@njit_internal
def law_core(d, rho, v_r, v_c, c_rate, c_accel, omega, R, d2, q_ref, gains, veh, accel,
             use_accel, guard):
    """``homing_law`` on tuples (3-vectors, the 4-tuple q_ref), returning tuples: what the
    compiled loop calls, so that it allocates nothing."""
    Vd = gains.Vd
    guarded = False
    if guard or G.norm(v_c) >= Vd:  # estimates; a known current only outside App. G's domain
        v_c, c_rate, c_accel, guarded = _guard_current(v_c, c_rate, c_accel, Vd,
                                                       gains.current_limit)
    v = G.add(v_r, v_c)  # velocity over ground, body frame
    vc_dot = G.sub(c_rate, G.cross(omega, v_c))  # v̇_c = -S(ω)v_c + Rᵀċ, (65) generalised

    # v_r^O (Sec. V-A, App. G) and the induced rotation ω_l: (78) generalised to a current
    # that varies in NED (docs/theory-currents.md): ω_l = -(1/V_d²) v_r^O × P y with
    # y = (|v_r^O + v_c|/ρ) v + Rᵀċ and P y = y - ((v_r^O)ᵀy / (v_r^O)ᵀd) d; Rᵀċ = 0 is (78).
    vro, s, c_perp = _reference_velocity(d, v_c, Vd)
    n = s + G.dot(d, v_c)  # |v_r^O + v_c|, as v_r^O + v_c = n d (62)
    y = axpy(n / rho, v, c_rate)
    beta = G.dot(vro, y) / s  # (v_r^O)ᵀ y / (v_r^O)ᵀ d, with (v_r^O)ᵀ d = s
    w = axpy(-beta, d, y)  # P y
    ivd2 = 1.0 / (Vd * Vd)
    vro_x_w = G.cross(vro, w)
    omega_l = G.scale(-ivd2, vro_x_w)
    omega_g = G.sub(omega_l, omega)

    # R_e from (6)/(20): first column v_r^O / V_d, second d2 projected and normalised.
    r1 = G.scale(1.0 / Vd, vro)
    d2p = axpy(-G.dot(d2, r1), r1, d2)
    d2p = G.scale(1.0 / G.norm(d2p), d2p)
    r3 = G.cross(r1, d2p)
    q = quat_continuous(quat_of_frame(r1, d2p, r3), q_ref)  # R_e = [r1, d2p, r3], Remark 1

    # Error variables (8), (9), (12) and the first line of (11)/(21).
    z1 = v_r[0] - Vd
    q0 = q[0]
    z3 = (q[1], q[2], q[3])
    # the forces of (2) but the inputs: bracket = f_v = S(ω)M v_r + D_v v_r + g_v, and f_ω
    bracket, f_w = eq2_terms_of(v_r, omega, G.row(R, 2), veh)
    tau_u = (G.dot(G.row(veh.Minv, 0), bracket) - gains.k1 * z1) / veh.Minv[0, 0]  # (11), (21)

    omega_d = G.add(G.mv(gains.K2, z3), omega_l)
    z4 = G.sub(omega, omega_d)

    # ω̇_d = K2 ż3 + ω̇_l (the paper omits it; here it is differentiated analytically).
    if use_accel:
        vr_dot = accel
    else:  # the first line of (2) / (17), M v̇_r = -bracket + b_v τ_u, with τ_u just computed
        vr_dot = G.mv(veh.Minv, (tau_u - bracket[0], -bracket[1], -bracket[2]))
    v_dot = G.add(vr_dot, vc_dot)
    d_dot = G.add(G.neg(G.cross(omega, d)),
                  G.scale(1.0 / rho, axpy(G.dot(d, v), d, G.neg(v))))  # (37)
    rho_dot = -G.dot(d, v)  # (36)
    dvc = G.dot(d, v_c)
    c_perp_dot = G.sub(G.sub(vc_dot, G.scale(G.dot(d_dot, v_c) + G.dot(d, vc_dot), d)),
                       G.scale(dvc, d_dot))
    s_dot = -G.dot(c_perp, c_perp_dot) / s
    vro_dot = G.sub(G.add(G.scale(s_dot, d), G.scale(s, d_dot)), c_perp_dot)
    n_dot = s_dot + G.dot(d_dot, v_c) + G.dot(d, vc_dot)
    c_rate_dot = G.sub(c_accel, G.cross(omega, c_rate))  # d/dt (Rᵀċ) = -S(ω)Rᵀċ + Rᵀc̈
    y_dot = G.add(G.add(G.scale(n_dot / rho - n * rho_dot / (rho * rho), v),
                        G.scale(n / rho, v_dot)), c_rate_dot)
    beta_dot = (G.dot(vro_dot, y) + G.dot(vro, y_dot)) / s - G.dot(vro, y) * s_dot / (s * s)
    w_dot = G.sub(G.sub(y_dot, G.scale(beta_dot, d)), G.scale(beta, d_dot))
    omega_l_dot = G.scale(-ivd2, G.add(G.cross(vro_dot, w), G.cross(vro, w_dot)))
    z3_dot = G.scale(0.5, G.add(G.scale(q0, omega_g), G.cross(omega_g, z3)))  # (10)
    omega_d_dot = G.add(G.mv(gains.K2, z3_dot), omega_l_dot)

    # u_ω, eq. (13) / (22): f_ω + J (ω̇_d + z3 - K3 z4).
    inner = G.sub(G.add(omega_d_dot, z3), G.mv(gains.K3, z4))
    u_omega = G.add(f_w, G.mv(veh.J, inner))

    tau = (tau_u, u_omega[0], u_omega[1], u_omega[2])
    z = (z1, q0 - 1.0, z3[0], z3[1], z3[2], z4[0], z4[1], z4[2])
    V2 = 0.5 * z1 * z1 + z[1] * z[1] + G.dot(z3, z3) + 0.5 * G.dot(z4, z4)
    return tau, omega_g, q, z, V2, omega_d, omega_d_dot, guarded


@njit
def homing_law(d, rho, v_r, v_c, c_rate, c_accel, omega, R, d2, q_ref, gains, veh, accel,
               use_accel, guard):
    """Evaluate the law once.

    Measurements (body frame, SI): target direction ``d`` (unit) and range ``rho`` from the USBL,
    water-relative velocity ``v_r`` (DVL), angular velocity ``omega`` (gyro), attitude ``R``
    (AHRS, body to NED, for g_v and g_ω), and optionally the measured linear acceleration
    ``accel`` (used for v̇_r when ``use_accel``; else the model, Remark 3).
    The current the law uses, in body axes: ``v_c`` = Rᵀc (zero, known, or the observer's
    estimate) and the NED current's first and second time derivatives ``c_rate`` = Rᵀċ and
    ``c_accel`` = Rᵀc̈ (zero for a current constant in NED, Section V; then v̇_c = -S(ω)v_c,
    eq. 65). ``guard``: apply the estimate guard (``guard_current``) - for estimates; a known
    current is used as given while |v_c| < V_d.
    Internal state: ``d2``, ``q_ref``. ``veh``: the law's (nominal) vehicle parameters.

    Returns ``(tau, omega_g, q, z, V2, omega_d, omega_d_dot, guarded)``: tau = [τ_u, τ_p, τ_q,
    τ_r]; ḋ2 = ω_g × d2; q the error quaternion; z = [z1, z2, z3 (3), z4 (3)]; V2 of Sec. IG.
    (Vectors are tuples inside: see ``vec3``.)
    """
    tau, omega_g, q, z, V2, omega_d, omega_d_dot, guarded = law_core(
        G.tup(d), rho, G.tup(v_r), G.tup(v_c), G.tup(c_rate), G.tup(c_accel), G.tup(omega), R,
        G.tup(d2), (q_ref[0], q_ref[1], q_ref[2], q_ref[3]), gains, veh, G.tup(accel),
        use_accel, guard)
    tau_a, q_a, z_a = law_arrays(tau, q, z)
    return tau_a, G.arr(omega_g), q_a, z_a, V2, G.arr(omega_d), G.arr(omega_d_dot), guarded


@njit
def law_arrays(tau, q, z):
    """The law's tuple outputs τ (4), q (4) and z (8) as arrays."""
    tau_a = np.empty(4)
    q_a = np.empty(4)
    for i in range(4):
        tau_a[i] = tau[i]
        q_a[i] = q[i]
    z_a = np.empty(8)
    for i in range(8):
        z_a[i] = z[i]
    return tau_a, q_a, z_a


@njit
def error_dynamics(z, gains):
    """The closed-loop error system of Appendix E (autonomous, whatever the vehicle)."""
    z1 = z[0]
    z2 = z[1]
    z3 = z[2:5]
    z4 = z[5:8]
    a = matvec(gains.K2, z3) + z4
    dz = np.empty(8)
    dz[0] = -gains.k1 * z1
    dz[1] = 0.5 * (dot(z3, matvec(gains.K2, z3)) + dot(z3, z4))
    dz[2:5] = -0.5 * ((z2 + 1.0) * a + cross_arr(a, z3))
    dz[5:8] = z3 - matvec(gains.K3, z4)
    return dz
