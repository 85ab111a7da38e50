"""Vehicle model: eqs. (1)-(2) of the paper, and (17) with an ocean current.

State of the plant, ``x`` (13 floats, SI units):
``[p (NED position, m), q (body-to-NED unit quaternion), v_r (velocity relative to the water,
body, m/s), ω (angular velocity, body, rad/s)]``. Without a current ``v_r = v``.
"""

from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np

from ..core.jit import njit, njit_inline
from ..core.layouts import N_PLANT  # noqa: F401 (the plant state's length)
from ..core.geometry import arr, dot, matvec, mv, quat_rate_body, rotmat_entries, rows

# Index ranges into the plant state.
POS = slice(0, 3)
QUAT = slice(3, 7)
VEL = slice(7, 10)
RATE = slice(10, 13)

# The arrays the compiled kernels take (a namedtuple is a numba-friendly record).
VehicleArrays = namedtuple(
    "VehicleArrays", ["M", "Minv", "J", "Jinv", "lin", "quad", "r_B", "W", "B", "flat"]
)  # flat: the same parameters in one vector (PARAMS_* offsets), as the plant's rates read them

# A vehicle as a record (``_jit.record_of``: the law's; each lane's plant vehicle, for the
# accelerometer): every VehicleArrays field but ``flat``, which numpy.record.flat would hide
# (neither ``homing.law_core`` nor ``linear_acceleration`` reads it).
VEHICLE_FIELDS = tuple(name for name in VehicleArrays._fields if name != "flat")

# Offsets of the parameters in VehicleArrays.flat (3x3 matrices row-major).
P_M, P_MINV, P_J, P_JINV, P_LIN, P_QUAD, P_RB, P_W, P_B = 0, 9, 18, 27, 36, 42, 48, 51, 52
N_PARAMS = 53


class ParameterError(ValueError):
    """An invalid parameter value: ``field`` names it, the message says what is allowed."""

    def __init__(self, field_name, message):
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


def _spd(field_name, A):
    A = np.asarray(A, dtype=float)
    if A.shape == (3,):
        A = np.diag(A)
    if A.shape != (3, 3) or not np.all(np.isfinite(A)):
        raise ParameterError(field_name, "must be 3 finite numbers (a diagonal) or a 3x3 matrix")
    if not np.allclose(A, A.T, rtol=1e-12, atol=0.0):
        raise ParameterError(field_name, "must be symmetric")
    eig = np.linalg.eigvalsh(A)
    if eig[0] <= 0.0:  # the signs of the off-diagonal terms are free (products of inertia)
        diag = np.diag(A)
        works = (f"; its diagonal alone, {[float(f'{x:.6g}') for x in diag]}, is"
                 if np.all(diag > 0.0) else "")
        raise ParameterError(
            field_name, f"must be symmetric positive definite (smallest eigenvalue "
                        f"{eig[0]:.6g} <= 0){works}")
    return A


@dataclass(frozen=True, eq=False)
class Vehicle:
    """Rigid-body parameters of eq. (2), in SI units.

    ``M`` and ``J`` include added mass and inertia (symmetric positive definite; diagonal in
    the paper, general by Remark 4). Damping coefficients are positive:
    ``linear_damping = [X_u, Y_v, Z_w, K_p, M_q, N_r]`` (N s/m, N m s/rad) and
    ``quadratic_damping = [X_|u|u, ..., N_|r|r]`` (N s²/m², N m s²/rad²).
    ``r_B`` is the centre of buoyancy relative to the centre of mass (body, m, z down).
    """

    name: str
    M: np.ndarray
    J: np.ndarray
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray
    weight_N: float
    buoyancy_N: float
    r_B: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_force_N: float = np.inf
    max_torque_Nm: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    source: str = ""

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("M", _spd("mass_matrix_kg", self.M))
        set_("J", _spd("inertia_kgm2", self.J))
        for key, name in (("linear_damping", "linear_damping"),
                          ("quadratic_damping", "quadratic_damping")):
            d = np.asarray(getattr(self, key), dtype=float)
            if d.shape != (6,) or not np.all(np.isfinite(d)) or np.any(d < 0.0):
                raise ParameterError(name, "must be 6 finite numbers >= 0 (X, Y, Z, K, M, N)")
            set_(key, d)
        if np.any(self.linear_damping[0:3] <= 0.0):
            raise ParameterError(
                "linear_damping", "X_u, Y_v and Z_w must be > 0: D_v must be positive definite "
                "(item 5 after eq. 2), and condition (14) divides by Y_v and Z_w")
        for key in ("weight_N", "buoyancy_N"):
            val = float(getattr(self, key))
            if not np.isfinite(val) or val < 0.0:
                raise ParameterError(key, f"must be a finite number >= 0, got {val}")
            set_(key, val)
        r_B = np.asarray(self.r_B, dtype=float)
        if r_B.shape != (3,) or not np.all(np.isfinite(r_B)):
            raise ParameterError("center_of_buoyancy_m", "must be 3 finite numbers")
        set_("r_B", r_B)
        f = float(self.max_force_N)
        t = np.asarray(self.max_torque_Nm, dtype=float)
        if not f > 0.0:
            raise ParameterError("max_force_N", f"must be > 0 (or inf), got {f}")
        if t.shape != (3,) or not np.all(t > 0.0):
            raise ParameterError("max_torque_Nm", "must be 3 numbers > 0 (or inf)")
        set_("max_force_N", f)
        set_("max_torque_Nm", t)

    @property
    def is_diagonal(self):
        return bool(np.all(self.M == np.diag(np.diag(self.M))))

    def r_min(self, desired_speed, with_current=False):
        """The smallest radius for which the theorems hold: (14), or (23) with a current;
        with a non-diagonal M, also (81) of Appendix J (proven there without a current only;
        with one, max((23), (81)) assumes (81) carries over as printed)."""
        Yv, Zw = self.linear_damping[1], self.linear_damping[2]
        factor = 2.0 if with_current else 1.0
        r = factor * self.M[0, 0] * desired_speed / min(Yv, Zw)
        if not self.is_diagonal:
            # (81) as printed, with |m12|, |m13|: the bound (88) takes magnitudes.
            m12, m13 = abs(self.M[0, 1]), abs(self.M[0, 2])
            Yvv, Zww = self.quadratic_damping[1], self.quadratic_damping[2]
            with np.errstate(divide="ignore"):
                r81 = max(max(2 * m12, m12 + m13) / Yvv, max(m12 + m13, 2 * m13) / Zww)
            r = max(r, r81)
        return float(r)

    def arrays(self):
        M, J = self.M.copy(), self.J.copy()
        Minv, Jinv = np.linalg.inv(self.M), np.linalg.inv(self.J)
        lin, quad, r_B = self.linear_damping.copy(), self.quadratic_damping.copy(), self.r_B.copy()
        flat = np.concatenate([M.ravel(), Minv.ravel(), J.ravel(), Jinv.ravel(), lin, quad, r_B,
                               [self.weight_N, self.buoyancy_N]]).astype(float)
        return VehicleArrays(M=M, Minv=Minv, J=J, Jinv=Jinv, lin=lin, quad=quad, r_B=r_B,
                             W=self.weight_N, B=self.buoyancy_N, flat=flat)

    def perturbed(self, factors_M, factors_J, factors_lin, factors_quad):
        """A copy with M, J (diagonal entries) and damping scaled by the given factors."""
        sM = np.sqrt(np.asarray(factors_M, float))
        sJ = np.sqrt(np.asarray(factors_J, float))
        return Vehicle(
            name=self.name + "-perturbed", M=self.M * np.outer(sM, sM),
            J=self.J * np.outer(sJ, sJ),
            linear_damping=self.linear_damping * np.asarray(factors_lin, float),
            quadratic_damping=self.quadratic_damping * np.asarray(factors_quad, float),
            weight_N=self.weight_N, buoyancy_N=self.buoyancy_N, r_B=self.r_B,
            max_force_N=self.max_force_N, max_torque_Nm=self.max_torque_Nm, source=self.source,
        )


@njit_inline
def eq2_terms(v_r, omega, down, M, J, lin, quad, r_B, W, B):
    """The forces and moments of (2) / (17) other than the inputs, body frame, as tuples:
    f_v = S(ω)M v_r + D_v(v_r) v_r + g_v(R) and f_ω = S(v_r)M v_r + S(ω)Jω + D_ω(ω)ω + g_ω(R),
    so that M v̇_r = -f_v + b_v τ_u and J ω̇ = -f_ω + u_ω. D(x) x per axis is
    (lin + quad |x|) x (items 5-6 after eq. 2); g_v = (B - W) Rᵀe3 and g_ω = S(r_B) Rᵀ[0, 0, B]
    (items 8-9), with ``down`` = Rᵀe3 = (R20, R21, R22). ``M``, ``J``: 3x3 as tuples of rows;
    ``lin``, ``quad``: the 6 damping coefficients [X, Y, Z, K, M, N]; ``r_B``: 3. The plant
    (``plant_rates_at``, also in the SIMD lane block) and the law (``homing.law_core``) both
    use it; inlined."""
    u, v, w = v_r[0], v_r[1], v_r[2]
    p, q, r = omega[0], omega[1], omega[2]
    Mu = M[0][0] * u + M[0][1] * v + M[0][2] * w
    Mv = M[1][0] * u + M[1][1] * v + M[1][2] * w
    Mw = M[2][0] * u + M[2][1] * v + M[2][2] * w
    Jp = J[0][0] * p + J[0][1] * q + J[0][2] * r
    Jq = J[1][0] * p + J[1][1] * q + J[1][2] * r
    Jr = J[2][0] * p + J[2][1] * q + J[2][2] * r
    gv = B - W
    fb0, fb1, fb2 = B * down[0], B * down[1], B * down[2]
    f_v = ((q * Mw - r * Mv) + (lin[0] + quad[0] * abs(u)) * u + gv * down[0],
           (r * Mu - p * Mw) + (lin[1] + quad[1] * abs(v)) * v + gv * down[1],
           (p * Mv - q * Mu) + (lin[2] + quad[2] * abs(w)) * w + gv * down[2])
    f_w = ((v * Mw - w * Mv) + (q * Jr - r * Jq) + (lin[3] + quad[3] * abs(p)) * p
           + (r_B[1] * fb2 - r_B[2] * fb1),
           (w * Mu - u * Mw) + (r * Jp - p * Jr) + (lin[4] + quad[4] * abs(q)) * q
           + (r_B[2] * fb0 - r_B[0] * fb2),
           (u * Mv - v * Mu) + (p * Jq - q * Jp) + (lin[5] + quad[5] * abs(r)) * r
           + (r_B[0] * fb1 - r_B[1] * fb0))
    return f_v, f_w


@njit_inline
def eq2_terms_of(v_r, omega, down, veh):
    """``eq2_terms`` with the parameters of a VehicleArrays (or its record)."""
    lin, quad = veh.lin, veh.quad
    return eq2_terms(v_r, omega, down, rows(veh.M), rows(veh.J),
                     (lin[0], lin[1], lin[2], lin[3], lin[4], lin[5]),
                     (quad[0], quad[1], quad[2], quad[3], quad[4], quad[5]),
                     (veh.r_B[0], veh.r_B[1], veh.r_B[2]), veh.W, veh.B)


@njit
def linear_acceleration(R, v_r, omega, tau_u, veh):
    """v̇_r from the first line of (2) / (17): M⁻¹[-f_v + b_v τ_u] (``eq2_terms``)."""
    f_v = eq2_terms_of(v_r, omega, (R[2, 0], R[2, 1], R[2, 2]), veh)[0]
    return arr(mv(veh.Minv, (-f_v[0] + tau_u, -f_v[1], -f_v[2])))


@njit
def angular_acceleration(R, v_r, omega, tau_pqr, veh):
    """ω̇ from the second line of (2) / (17): J⁻¹[-f_ω + u_ω] (``eq2_terms``)."""
    f_w = eq2_terms_of(v_r, omega, (R[2, 0], R[2, 1], R[2, 2]), veh)[1]
    return arr(mv(veh.Jinv, (-f_w[0] + tau_pqr[0], -f_w[1] + tau_pqr[1],
                             -f_w[2] + tau_pqr[2])))


@njit_inline
def kinematics_at(xs, xo, vc, vo, out, oo, st):
    """ṗ = R v_r + v_c (eq. 1 with v = v_r + Rᵀv_c) and q̇ = ½ q ⊗ [0, ω] into out[0:7], from
    the plant state; returns Rᵀ e3 = (R20, R21, R22), the NED down axis in the body, for the
    restoring terms. Strided access (``_at``): row r of the state is ``xs[xo + r st]``, of
    the current ``vc[vo + r st]``, of the output ``out[oo + r st]``; st = 1 for one vehicle's
    vectors, the lane count for a block of vehicles (lanes.py), where the loop over lanes
    compiles to SIMD. Shared by every plant model; inlined into them."""
    qw, qx, qy, qz = xs[xo + 3 * st], xs[xo + 4 * st], xs[xo + 5 * st], xs[xo + 6 * st]
    u, v, w = xs[xo + 7 * st], xs[xo + 8 * st], xs[xo + 9 * st]
    p, q, r = xs[xo + 10 * st], xs[xo + 11 * st], xs[xo + 12 * st]
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = rotmat_entries(qw, qx, qy, qz)  # body to NED
    out[oo] = R00 * u + R01 * v + R02 * w + vc[vo]
    out[oo + st] = R10 * u + R11 * v + R12 * w + vc[vo + st]
    out[oo + 2 * st] = R20 * u + R21 * v + R22 * w + vc[vo + 2 * st]
    dq0, dq1, dq2, dq3 = quat_rate_body(qw, qx, qy, qz, p, q, r)  # unpacked: the lane loop
    out[oo + 3 * st] = dq0  # stays SIMD (a tuple indexed in a loop does not)
    out[oo + 4 * st] = dq1
    out[oo + 5 * st] = dq2
    out[oo + 6 * st] = dq3
    return R20, R21, R22


@njit_inline
def kinematics_into(x, current_ned, out):
    """``kinematics_at`` on one vehicle's vectors x (13), current (3), out."""
    return kinematics_at(x, 0, current_ned, 0, out, 0, 1)


@njit_inline
def plant_rates_at(xs, xo, tau, to, vc, vo, P, po, out, oo, st):
    """ẋ of the plant into ``out`` (13), without allocating: the kinematics
    (``kinematics_at``) and the dynamics (2)/(17) with the forces of ``eq2_terms``. Strided access as in ``kinematics_at``: ``tau = [τ_u, τ_p, τ_q, τ_r]`` at
    ``tau[to + r st]``, the parameters (VehicleArrays.flat layout, P_* offsets) at
    ``P[po + r st]``. Inlined into its callers (see ``_jit.njit_inline``)."""
    u, v, w = xs[xo + 7 * st], xs[xo + 8 * st], xs[xo + 9 * st]
    p, q, r = xs[xo + 10 * st], xs[xo + 11 * st], xs[xo + 12 * st]
    R20, R21, R22 = kinematics_at(xs, xo, vc, vo, out, oo, st)
    M = po + P_M * st
    a = po + P_MINV * st
    J = po + P_J * st
    b = po + P_JINV * st
    lin = po + P_LIN * st
    quad = po + P_QUAD * st
    rb = po + P_RB * st
    f_v, f_w = eq2_terms(
        (u, v, w), (p, q, r), (R20, R21, R22),
        ((P[M], P[M + st], P[M + 2 * st]), (P[M + 3 * st], P[M + 4 * st], P[M + 5 * st]),
         (P[M + 6 * st], P[M + 7 * st], P[M + 8 * st])),
        ((P[J], P[J + st], P[J + 2 * st]), (P[J + 3 * st], P[J + 4 * st], P[J + 5 * st]),
         (P[J + 6 * st], P[J + 7 * st], P[J + 8 * st])),
        (P[lin], P[lin + st], P[lin + 2 * st], P[lin + 3 * st], P[lin + 4 * st],
         P[lin + 5 * st]),
        (P[quad], P[quad + st], P[quad + 2 * st], P[quad + 3 * st], P[quad + 4 * st],
         P[quad + 5 * st]),
        (P[rb], P[rb + st], P[rb + 2 * st]), P[po + P_W * st], P[po + P_B * st])
    # M v̇_r = -f_v + b_v τ_u
    f0, f1, f2 = -f_v[0] + tau[to], -f_v[1], -f_v[2]
    out[oo + 7 * st] = P[a] * f0 + P[a + st] * f1 + P[a + 2 * st] * f2
    out[oo + 8 * st] = P[a + 3 * st] * f0 + P[a + 4 * st] * f1 + P[a + 5 * st] * f2
    out[oo + 9 * st] = P[a + 6 * st] * f0 + P[a + 7 * st] * f1 + P[a + 8 * st] * f2
    # J ω̇ = -f_ω + u_ω
    m0 = -f_w[0] + tau[to + st]
    m1 = -f_w[1] + tau[to + 2 * st]
    m2 = -f_w[2] + tau[to + 3 * st]
    out[oo + 10 * st] = P[b] * m0 + P[b + st] * m1 + P[b + 2 * st] * m2
    out[oo + 11 * st] = P[b + 3 * st] * m0 + P[b + 4 * st] * m1 + P[b + 5 * st] * m2
    out[oo + 12 * st] = P[b + 6 * st] * m0 + P[b + 7 * st] * m1 + P[b + 8 * st] * m2


@njit_inline
def plant_rates(x, tau, P, current_ned, out):
    """``plant_rates_at`` on one vehicle's vectors: x (13), tau (4), P = VehicleArrays.flat,
    the current (3) and out (13)."""
    plant_rates_at(x, 0, tau, 0, current_ned, 0, P, 0, out, 0, 1)


@njit_inline
def plant_derivative_into(x, tau, veh, current_ned, out):
    """``plant_rates`` with the parameters of a VehicleArrays record (inlined, as it)."""
    plant_rates(x, tau, veh.flat, current_ned, out)


@njit
def plant_derivative(x, tau, veh, current_ned):
    """ẋ of the plant (see ``plant_derivative_into``), as a new array."""
    dx = np.empty(N_PLANT)
    plant_derivative_into(x, tau, veh, current_ned, dx)
    return dx


@njit
def kinetic_energy(x, veh):
    """T = ½ v_rᵀ M v_r + ½ ωᵀ J ω (relative to the water)."""
    v_r = x[7:10]
    omega = x[10:13]
    return 0.5 * (dot(v_r, matvec(veh.M, v_r)) + dot(omega, matvec(veh.J, omega)))
