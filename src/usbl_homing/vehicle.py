"""Vehicle model: eqs. (1)-(2) of the paper, and (17) with an ocean current.

State of the plant, ``x`` (13 floats, SI units):
``[p (NED position, m), q (body-to-NED unit quaternion), v_r (velocity relative to the water,
body, m/s), ω (angular velocity, body, rad/s)]``. Without a current ``v_r = v``.
"""

from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np

from ._jit import njit, njit_inline
from .rotations import cross, dot3, matvec, rotmat_entries

# Index ranges into the plant state.
POS = slice(0, 3)
QUAT = slice(3, 7)
VEL = slice(7, 10)
RATE = slice(10, 13)
N_PLANT = 13

# The arrays the compiled kernels take (a namedtuple is a numba-friendly record).
VehicleArrays = namedtuple(
    "VehicleArrays", ["M", "Minv", "J", "Jinv", "lin", "quad", "r_B", "W", "B", "flat"]
)  # flat: the same parameters in one vector (PARAMS_* offsets), as the plant's rates read them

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


@njit
def restoring_force(R, veh):
    """g_v(R) = Rᵀ [0, 0, B - W]: enters (2) as -g_v, so a heavy vehicle sinks (z down)."""
    return (veh.B - veh.W) * R[2, :].copy()


@njit
def restoring_moment(R, veh):
    """g_ω(R) = S(r_B) Rᵀ [0, 0, B], item 9 after eq. (2)."""
    return cross(veh.r_B, veh.B * R[2, :].copy())


@njit
def linear_drag(v_r, veh):
    """D_v(v_r) v_r, item 5 after eq. (2)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = (veh.lin[i] + veh.quad[i] * abs(v_r[i])) * v_r[i]
    return out


@njit
def angular_drag(omega, veh):
    """D_ω(ω) ω, item 6 after eq. (2)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = (veh.lin[3 + i] + veh.quad[3 + i] * abs(omega[i])) * omega[i]
    return out


@njit
def linear_acceleration(R, v_r, omega, tau_u, veh):
    """v̇_r from the first line of (2) / (17): M⁻¹[-S(ω)M v_r - D_v v_r - g_v + b_v τ_u]."""
    Mv = matvec(veh.M, v_r)
    rhs = -cross(omega, Mv) - linear_drag(v_r, veh) - restoring_force(R, veh)
    rhs[0] += tau_u
    return matvec(veh.Minv, rhs)


@njit
def angular_acceleration(R, v_r, omega, tau_pqr, veh):
    """ω̇ from the second line of (2) / (17):
    J⁻¹[-S(v_r)M v_r - S(ω)J ω - D_ω ω - g_ω + u_ω]."""
    rhs = (-cross(v_r, matvec(veh.M, v_r)) - cross(omega, matvec(veh.J, omega))
           - angular_drag(omega, veh) - restoring_moment(R, veh) + tau_pqr)
    return matvec(veh.Jinv, rhs)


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
    out[oo + 3 * st] = 0.5 * (-qx * p - qy * q - qz * r)
    out[oo + 4 * st] = 0.5 * (qw * p + qy * r - qz * q)
    out[oo + 5 * st] = 0.5 * (qw * q - qx * r + qz * p)
    out[oo + 6 * st] = 0.5 * (qw * r + qx * q - qy * p)
    return R20, R21, R22


@njit_inline
def kinematics_into(x, current_ned, out):
    """``kinematics_at`` on one vehicle's vectors x (13), current (3), out."""
    return kinematics_at(x, 0, current_ned, 0, out, 0, 1)


@njit_inline
def plant_rates_at(xs, xo, tau, to, vc, vo, P, po, out, oo, st):
    """ẋ of the plant into ``out`` (13), without allocating: the kinematics
    (``kinematics_at``) and the dynamics (2)/(17) written out in scalars (the hot loop's
    version of ``linear_acceleration`` / ``angular_acceleration``; a test checks that they
    agree). Strided access as in ``kinematics_at``: ``tau = [τ_u, τ_p, τ_q, τ_r]`` at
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
    Mu = P[M] * u + P[M + st] * v + P[M + 2 * st] * w
    Mv = P[M + 3 * st] * u + P[M + 4 * st] * v + P[M + 5 * st] * w
    Mw = P[M + 6 * st] * u + P[M + 7 * st] * v + P[M + 8 * st] * w
    Jp = P[J] * p + P[J + st] * q + P[J + 2 * st] * r
    Jq = P[J + 3 * st] * p + P[J + 4 * st] * q + P[J + 5 * st] * r
    Jr = P[J + 6 * st] * p + P[J + 7 * st] * q + P[J + 8 * st] * r
    # g_v = (B - W) Rᵀ e3 and g_ω = S(r_B) Rᵀ [0, 0, B]: Rᵀ e3 = [R20, R21, R22]
    B = P[po + P_B * st]
    gv = B - P[po + P_W * st]
    fb0, fb1, fb2 = B * R20, B * R21, B * R22
    rb0, rb1, rb2 = P[rb], P[rb + st], P[rb + 2 * st]
    # M v̇_r = -S(ω)M v_r - D_v v_r - g_v + b_v τ_u
    f0 = -(q * Mw - r * Mv) - (P[lin] + P[quad] * abs(u)) * u - gv * R20 + tau[to]
    f1 = -(r * Mu - p * Mw) - (P[lin + st] + P[quad + st] * abs(v)) * v - gv * R21
    f2 = -(p * Mv - q * Mu) - (P[lin + 2 * st] + P[quad + 2 * st] * abs(w)) * w - gv * R22
    out[oo + 7 * st] = P[a] * f0 + P[a + st] * f1 + P[a + 2 * st] * f2
    out[oo + 8 * st] = P[a + 3 * st] * f0 + P[a + 4 * st] * f1 + P[a + 5 * st] * f2
    out[oo + 9 * st] = P[a + 6 * st] * f0 + P[a + 7 * st] * f1 + P[a + 8 * st] * f2
    # J ω̇ = -S(v_r)M v_r - S(ω)J ω - D_ω ω - g_ω + u_ω
    m0 = (-(v * Mw - w * Mv) - (q * Jr - r * Jq) - (P[lin + 3 * st] + P[quad + 3 * st] * abs(p))
          * p - (rb1 * fb2 - rb2 * fb1) + tau[to + st])
    m1 = (-(w * Mu - u * Mw) - (r * Jp - p * Jr) - (P[lin + 4 * st] + P[quad + 4 * st] * abs(q))
          * q - (rb2 * fb0 - rb0 * fb2) + tau[to + 2 * st])
    m2 = (-(u * Mv - v * Mu) - (p * Jq - q * Jp) - (P[lin + 5 * st] + P[quad + 5 * st] * abs(r))
          * r - (rb0 * fb1 - rb1 * fb0) + tau[to + 3 * st])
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
    return 0.5 * (dot3(v_r, matvec(veh.M, v_r)) + dot3(omega, matvec(veh.J, omega)))
