"""Tests of usbl_homing.model.vehicle: eq. (2)/(17), energy dissipation, closed-form surge decay,
restoring terms (NOTES.md sign conventions, checked against Fossen's closed-form g(eta)),
parameter validation and R_min of (14), (23), (81)."""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from usbl_homing.engine.simulation import rk4_plant
from usbl_homing.model.vehicle import (N_PLANT, ParameterError, Vehicle, angular_acceleration,
                                 kinetic_energy, linear_acceleration, plant_derivative)

N_CASES = 200

M_DIAG = np.array([30.0, 50.0, 50.0])
J_DIAG = np.array([2.0, 10.0, 10.0])
# Non-diagonal symmetric positive-definite M and J (Remark 4).
M_FULL = np.array([[30.0, 3.0, 2.0], [3.0, 50.0, 4.0], [2.0, 4.0, 50.0]])
J_FULL = np.array([[2.0, 0.1, -0.2], [0.1, 10.0, 0.5], [-0.2, 0.5, 10.0]])
LIN = np.array([10.0, 40.0, 45.0, 3.0, 15.0, 16.0])  # X_u, Y_v, Z_w, K_p, M_q, N_r
QUAD = np.array([20.0, 80.0, 90.0, 1.0, 10.0, 12.0])  # X_|u|u, ..., N_|r|r
WEIGHT = 490.5


def make_vehicle(M=M_DIAG, J=J_DIAG, lin=LIN, quad_=QUAD, W=WEIGHT, B=WEIGHT, r_B=(0, 0, 0),
                 **kw):
    return Vehicle(name="test", M=M, J=J, linear_damping=lin, quadratic_damping=quad_,
                   weight_N=W, buoyancy_N=B, r_B=np.asarray(r_B, float), **kw)


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def state(p, q, v_r, omega):
    x = np.empty(N_PLANT)
    x[0:3], x[3:7], x[7:10], x[10:13] = p, q, v_r, omega
    return x


def rotmat(q):
    """Independent body-to-NED matrix from scipy (scalar-last input)."""
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


def skew_ref(x):
    return np.column_stack([np.cross(x, e) for e in np.eye(3)])


def fossen_restoring(rpy, W, B, r_b):
    """Fossen's closed-form g(eta) (Handbook of Marine Craft Hydrodynamics, eq. 4.6) for
    r_G = 0 and r_B = [x_b, y_b, z_b] in NED body axes; the dynamics carry -g.
    Returns (force, moment)."""
    phi, theta, _ = rpy
    x_b, y_b, z_b = r_b
    cph, sph, cth, sth = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    f = np.array([(W - B) * sth, -(W - B) * cth * sph, -(W - B) * cth * cph])
    m = np.array([y_b * B * cth * cph - z_b * B * cth * sph,
                  -z_b * B * sth - x_b * B * cth * cph,
                  x_b * B * cth * sph + y_b * B * sth])
    return f, m


ZERO3 = np.zeros(3)
ZERO_TAU = np.zeros(4)


# --- (a) energy dissipation -------------------------------------------------------------


def dissipation(x, lin, quad_):
    """-vᵀ D(v) v - ωᵀ D(ω) ω, with the diagonal damping of items 5-6 after eq. (2)."""
    nu = x[7:13]
    return -np.sum((lin + quad_ * np.abs(nu)) * nu * nu)


def energy_ref(x, M, J):
    v, w = x[7:10], x[10:13]
    return 0.5 * v @ M @ v + 0.5 * w @ J @ w


@pytest.mark.parametrize("M, J", [(M_DIAG, J_DIAG), (M_FULL, J_FULL)], ids=["diagonal", "full"])
def test_unforced_kinetic_energy_never_increases(M, J):
    veh = make_vehicle(M=M, J=J)
    arr = veh.arrays()
    rng = np.random.default_rng(20)
    dt, n_steps = 0.02, 150
    for _ in range(N_CASES):
        x = state(rng.normal(size=3), random_quat(rng), rng.uniform(-2, 2, 3),
                  rng.uniform(-1, 1, 3))
        T = kinetic_energy(x, arr)
        assert T == pytest.approx(energy_ref(x, veh.M, veh.J), rel=1e-14)
        T0 = T
        for _ in range(n_steps):
            x = rk4_plant(x, ZERO_TAU, dt, arr, ZERO3)
            T_new = kinetic_energy(x, arr)
            assert T_new <= T + 1e-13 * T0
            T = T_new
        assert T < 0.5 * T0  # and it actually decays (3 s >> the damping time constants)


@pytest.mark.parametrize("M, J", [(M_DIAG, J_DIAG), (M_FULL, J_FULL)], ids=["diagonal", "full"])
def test_kinetic_energy_rate_equals_damping_power(M, J):
    """dT/dt = -vᵀD(v)v - ωᵀD(ω)ω: the Coriolis terms of (2) do no work (r_B = 0, W = B).
    Measured by a central difference of T over one RK4 step forward and one backward."""
    veh = make_vehicle(M=M, J=J)
    arr = veh.arrays()
    rng = np.random.default_rng(21)
    h = 1e-4
    for _ in range(N_CASES):
        x = state(rng.normal(size=3), random_quat(rng), rng.uniform(-2, 2, 3),
                  rng.uniform(-1, 1, 3))
        dT = (kinetic_energy(rk4_plant(x, ZERO_TAU, h, arr, ZERO3), arr)
              - kinetic_energy(rk4_plant(x, ZERO_TAU, -h, arr, ZERO3), arr)) / (2 * h)
        assert dT == pytest.approx(dissipation(x, LIN, QUAD), rel=1e-6)


# --- (b) free surge: closed form ---------------------------------------------------------


def surge_closed_form(t, u0, m_u, X_u, X_uu):
    """m_u du/dt = -(X_u + X_uu |u|) u, for u0 > 0: u(t) and x(t) = ∫u."""
    a, b = X_u / m_u, X_uu / m_u
    E = np.exp(-a * t)
    u = a * u0 * E / (a + b * u0 * (1.0 - E))
    x = np.log1p(b * u0 / a * (1.0 - E)) / b
    return u, x


@pytest.mark.parametrize("u0", [1.5, -1.5, 0.3])
def test_free_surge_matches_closed_form(u0):
    veh = make_vehicle()
    arr = veh.arrays()
    rng = np.random.default_rng(22)
    q = random_quat(rng)  # any fixed attitude: surge is along the body x-axis R e1
    e1_ned = rotmat(q)[:, 0]
    p0 = rng.normal(size=3)
    m_u, X_u, X_uu = M_DIAG[0], LIN[0], QUAD[0]
    dt, n_steps = 0.01, 1000
    x = state(p0, q, [u0, 0.0, 0.0], ZERO3)
    s = np.sign(u0)  # the solution for u0 < 0 is the mirror image of that for |u0|
    for k in range(1, n_steps + 1):
        x = rk4_plant(x, ZERO_TAU, dt, arr, ZERO3)
        u_ref, dist_ref = surge_closed_form(k * dt, abs(u0), m_u, X_u, X_uu)
        assert x[7] == pytest.approx(s * u_ref, rel=1e-8)
        np.testing.assert_allclose(x[0:3], p0 + s * dist_ref * e1_ned, rtol=0,
                                   atol=1e-8 * abs(dist_ref) + 1e-14)
        np.testing.assert_array_equal(x[8:13], 0.0)  # v, w, ω stay exactly zero
    # The closed-form distance agrees with a quadrature of the closed-form speed.
    t_end = n_steps * dt
    integral, _ = quad(lambda t: surge_closed_form(t, abs(u0), m_u, X_u, X_uu)[0], 0.0, t_end,
                       epsabs=1e-13, epsrel=1e-13)
    assert surge_closed_form(t_end, abs(u0), m_u, X_u, X_uu)[1] == pytest.approx(integral,
                                                                                 rel=1e-10)


def test_surge_thrust_reaches_terminal_speed():
    """With constant thrust tau_u the surge speed tends to the root of
    X_u u + X_uu u² = tau_u (force balance)."""
    veh = make_vehicle()
    arr = veh.arrays()
    tau_u = 50.0
    u_inf = (-LIN[0] + np.sqrt(LIN[0] ** 2 + 4 * QUAD[0] * tau_u)) / (2 * QUAD[0])
    x = state(ZERO3, [1.0, 0, 0, 0], ZERO3, ZERO3)
    for _ in range(3000):
        x = rk4_plant(x, np.array([tau_u, 0, 0, 0]), 0.01, arr, ZERO3)
    assert x[7] == pytest.approx(u_inf, rel=1e-9)


# --- (c) restoring force and moment ------------------------------------------------------


@pytest.mark.parametrize("roll", [0.05, -0.05, 0.2])
def test_buoyancy_above_cg_rights_a_roll(roll):
    zB = 0.02
    veh = make_vehicle(r_B=[0.0, 0.0, -zB])  # CB above the CM (z down)
    arr = veh.arrays()
    q = np.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0])  # pure roll
    x = state(ZERO3, q, ZERO3, ZERO3)
    dx = plant_derivative(x, ZERO_TAU, arr, ZERO3)
    p_dot = dx[10]
    assert p_dot * roll < 0.0  # the moment opposes the roll
    assert p_dot == pytest.approx(-zB * WEIGHT * np.sin(roll) / J_DIAG[0], rel=1e-12)
    np.testing.assert_allclose(dx[11:13], 0.0, atol=1e-15)
    np.testing.assert_allclose(dx[7:10], 0.0, atol=1e-15)  # W = B: no net force
    # Integrated, the roll angle swings back towards zero (first half swing).
    for _ in range(20):
        x = rk4_plant(x, ZERO_TAU, 0.01, arr, ZERO3)
    assert x[10] * roll < 0.0


def test_restoring_terms_match_fossen_closed_form():
    rng = np.random.default_rng(23)
    for W, B, r_b in ((WEIGHT, WEIGHT, [0.0, 0.0, -0.03]), (WEIGHT + 20.0, WEIGHT, [0.0, 0.0, -0.03]),
                      (WEIGHT - 20.0, WEIGHT, [0.02, -0.01, -0.03])):
        veh = make_vehicle(W=W, B=B, r_B=r_b)
        arr = veh.arrays()
        for _ in range(N_CASES // 4):
            rpy = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5),
                            rng.uniform(-np.pi, np.pi)])
            r = Rotation.from_euler("ZYX", rpy[::-1])
            x, y, z, w = r.as_quat()
            st = state(ZERO3, [w, x, y, z], ZERO3, ZERO3)  # at rest: only restoring terms
            dx = plant_derivative(st, ZERO_TAU, arr, ZERO3)
            f, m = fossen_restoring(rpy, W, B, r_b)
            np.testing.assert_allclose(dx[7:10], np.linalg.solve(veh.M, -f), rtol=0,
                                       atol=1e-12)
            np.testing.assert_allclose(dx[10:13], np.linalg.solve(veh.J, -m), rtol=0,
                                       atol=1e-12)


@pytest.mark.parametrize("W, B, sign", [(WEIGHT + 20.0, WEIGHT, +1.0),
                                        (WEIGHT - 20.0, WEIGHT, -1.0)])
def test_heavy_vehicle_sinks_and_light_one_rises(W, B, sign):
    veh = make_vehicle(W=W, B=B)
    arr = veh.arrays()
    x = state(ZERO3, [1.0, 0, 0, 0], ZERO3, ZERO3)
    dx = plant_derivative(x, ZERO_TAU, arr, ZERO3)
    assert dx[9] == pytest.approx((W - B) / M_DIAG[2], rel=1e-12)  # +z NED is down
    for _ in range(100):
        x = rk4_plant(x, ZERO_TAU, 0.01, arr, ZERO3)
    assert sign * x[2] > 0.0
    assert sign * x[9] > 0.0


# --- (d) kinematics and the equations of motion ------------------------------------------


def test_position_rate_is_R_v_r_plus_current():
    rng = np.random.default_rng(24)
    veh = make_vehicle(M=M_FULL, J=J_FULL, r_B=[0.01, -0.02, -0.03])
    arr = veh.arrays()
    for _ in range(N_CASES):
        q = random_quat(rng)
        v_r, omega, vc = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        x = state(rng.normal(size=3), q, v_r, omega)
        dx = plant_derivative(x, rng.normal(size=4), arr, vc)
        np.testing.assert_allclose(dx[0:3], rotmat(q) @ v_r + vc, rtol=0, atol=1e-12)
        # Attitude rate: R_dot = R S(ω) (after eq. 1), by a central difference of R(q).
        h = 1e-6
        R_dot = (rotmat((q + h * dx[3:7]) / np.linalg.norm(q + h * dx[3:7]))
                 - rotmat((q - h * dx[3:7]) / np.linalg.norm(q - h * dx[3:7]))) / (2 * h)
        np.testing.assert_allclose(R_dot, rotmat(q) @ skew_ref(omega), rtol=0, atol=1e-8)


def test_dynamics_satisfy_eq2_and_eq17():
    """Residual of (2) / (17) written out with numpy (relative velocity v_r; restoring terms in
    the NOTES.md convention), for random states, forces, torques and currents."""
    rng = np.random.default_rng(25)
    r_B = np.array([0.01, -0.02, -0.03])
    for M, J, W in ((M_DIAG, J_DIAG, WEIGHT), (M_FULL, J_FULL, WEIGHT + 10.0)):
        veh = make_vehicle(M=M, J=J, W=W, B=WEIGHT, r_B=r_B)
        arr = veh.arrays()
        for _ in range(N_CASES // 2):
            q = random_quat(rng)
            R = rotmat(q)
            v, w = rng.normal(size=3), rng.normal(size=3)
            tau = rng.normal(size=4) * 10
            dx = plant_derivative(state(ZERO3, q, v, w), tau, arr, rng.normal(size=3))
            Dv = (LIN[:3] + QUAD[:3] * np.abs(v)) * v
            Dw = (LIN[3:] + QUAD[3:] * np.abs(w)) * w
            g_v = R.T @ [0.0, 0.0, WEIGHT - W]  # (B - W): enters with a minus, heavy sinks
            g_w = np.cross(r_B, R.T @ [0.0, 0.0, WEIGHT])
            Mm = np.diag(M) if np.ndim(M) == 1 else np.asarray(M)
            Jm = np.diag(J) if np.ndim(J) == 1 else np.asarray(J)
            res_v = Mm @ dx[7:10] - (-np.cross(w, Mm @ v) - Dv - g_v + [tau[0], 0, 0])
            res_w = Jm @ dx[10:13] - (-np.cross(v, Mm @ v) - np.cross(w, Jm @ w) - Dw - g_w
                                      + tau[1:])
            np.testing.assert_allclose(res_v, 0.0, atol=1e-10)
            np.testing.assert_allclose(res_w, 0.0, atol=1e-10)
            # the readable forms the law and the accelerometer use give the same numbers
            np.testing.assert_allclose(linear_acceleration(R, v, w, tau[0], arr), dx[7:10],
                                       rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(angular_acceleration(R, v, w, tau[1:], arr), dx[10:13],
                                       rtol=1e-12, atol=1e-12)


# --- (e) validation ----------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, field", [
    (dict(M=[30.0, -50.0, 50.0]), "mass_matrix_kg"),
    (dict(M=[30.0, 0.0, 50.0]), "mass_matrix_kg"),
    (dict(M=[[30.0, 40.0, 0.0], [40.0, 50.0, 0.0], [0.0, 0.0, 50.0]]), "mass_matrix_kg"),  # indef.
    (dict(M=[[30.0, 1.0, 0.0], [0.0, 50.0, 0.0], [0.0, 0.0, 50.0]]), "mass_matrix_kg"),  # asym.
    (dict(M=[30.0, np.nan, 50.0]), "mass_matrix_kg"),
    (dict(M=np.eye(2)), "mass_matrix_kg"),
    (dict(J=[2.0, 10.0, -10.0]), "inertia_kgm2"),
    (dict(J=[[2.0, 2.0, 0.0], [2.0, 2.0, 0.0], [0.0, 0.0, 10.0]]), "inertia_kgm2"),  # singular
    (dict(J=[[2.0, 0.5, 0.0], [0.4, 10.0, 0.0], [0.0, 0.0, 10.0]]), "inertia_kgm2"),  # asym.
    (dict(lin=[10.0, 40.0, 45.0, -3.0, 15.0, 16.0]), "linear_damping"),
    (dict(lin=[10.0, 0.0, 45.0, 3.0, 15.0, 16.0]), "linear_damping"),  # Y_v = 0
    (dict(lin=[10.0, 40.0, 0.0, 3.0, 15.0, 16.0]), "linear_damping"),  # Z_w = 0
    (dict(lin=[10.0, 40.0, 45.0]), "linear_damping"),
    (dict(quad_=[20.0, -80.0, 90.0, 1.0, 10.0, 12.0]), "quadratic_damping"),
    (dict(W=-1.0), "weight_N"),
    (dict(B=np.inf), "buoyancy_N"),
    (dict(r_B=[0.0, 0.0]), "center_of_buoyancy_m"),
    (dict(max_force_N=0.0), "max_force_N"),
    (dict(max_torque_Nm=[1.0, -1.0, 1.0]), "max_torque_Nm"),
])
def test_invalid_parameters_raise_parameter_error_naming_field(kwargs, field):
    with pytest.raises(ParameterError, match=field) as info:
        make_vehicle(**kwargs)
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


def test_valid_nondiagonal_vehicle_is_accepted():
    veh = make_vehicle(M=M_FULL, J=J_FULL)
    assert not veh.is_diagonal
    assert make_vehicle().is_diagonal
    np.testing.assert_array_equal(veh.M, M_FULL)


# --- (f) R_min -----------------------------------------------------------------------------


@pytest.mark.parametrize("V_d", [0.5, 1.0, 2.0])
def test_r_min_diagonal_eq14_and_eq23(V_d):
    veh = make_vehicle()
    r14 = M_DIAG[0] * V_d / min(LIN[1], LIN[2])  # m_u V_d / min(Y_v, Z_w)
    assert veh.r_min(V_d) == pytest.approx(r14, rel=1e-14)
    assert veh.r_min(V_d, with_current=True) == pytest.approx(2.0 * r14, rel=1e-14)
    # min(Y_v, Z_w) with Z_w the smaller one.
    veh2 = make_vehicle(lin=[10.0, 40.0, 25.0, 3.0, 15.0, 16.0])
    assert veh2.r_min(V_d) == pytest.approx(M_DIAG[0] * V_d / 25.0, rel=1e-14)


def r81(M, Yvv, Zww):
    """Appendix J, (81): max(max(2m12, m12+m13)/Y_|v|v, max(m12+m13, 2m13)/Z_|w|w)."""
    m12, m13 = M[0, 1], M[0, 2]
    return max(max(2 * m12, m12 + m13) / Yvv, max(m12 + m13, 2 * m13) / Zww)


@pytest.mark.parametrize("quad_", [QUAD, np.array([20.0, 0.05, 0.08, 1.0, 10.0, 12.0])],
                         ids=["eq14-dominates", "eq81-dominates"])
def test_r_min_nondiagonal_respects_eq81(quad_):
    veh = make_vehicle(M=M_FULL, quad_=quad_)
    V_d = 1.0
    r14 = M_FULL[0, 0] * V_d / min(LIN[1], LIN[2])
    r_81 = r81(M_FULL, quad_[1], quad_[2])
    r = veh.r_min(V_d)
    assert r == pytest.approx(max(r14, r_81), rel=1e-14)
    assert r >= r14 and r >= r_81
    # Hand values for M_FULL (m12 = 3, m13 = 2): (81) = max(6/Y_|v|v, 5/Z_|w|w).
    assert r_81 == pytest.approx(max(6.0 / quad_[1], 5.0 / quad_[2]), rel=1e-15)


@pytest.mark.parametrize("signs", [(-1, -1), (-1, 1), (1, -1)], ids=["--", "-+", "+-"])
def test_r_min_eq81_with_negative_couplings(signs):
    """(81) with m12 or m13 negative: Appendix J's bound (88) takes |v||w| (m12|w| + m13|v|),
    so the magnitudes enter; a negative coupling gives the R_min of its positive mirror
    (written out here with |m12|, |m13|), never a smaller one."""
    quad_ = np.array([20.0, 0.05, 0.08, 1.0, 10.0, 12.0])  # (81) dominates
    M = M_FULL.copy()
    M[0, 1] = M[1, 0] = signs[0] * abs(M_FULL[0, 1])
    M[0, 2] = M[2, 0] = signs[1] * abs(M_FULL[0, 2])
    assert np.linalg.eigvalsh(M)[0] > 0
    m12, m13 = abs(M[0, 1]), abs(M[0, 2])
    r_81 = max(max(2 * m12, m12 + m13) / quad_[1], max(m12 + m13, 2 * m13) / quad_[2])
    r14 = M[0, 0] * 1.0 / min(LIN[1], LIN[2])
    assert r_81 > r14
    veh = make_vehicle(M=M, quad_=quad_)
    assert veh.r_min(1.0) == pytest.approx(r_81, rel=1e-14)
    assert veh.r_min(1.0) == pytest.approx(make_vehicle(M=M_FULL, quad_=quad_).r_min(1.0),
                                           rel=1e-14)
    # (81) as printed with the signed entries is never larger, and smaller with m12 < 0
    assert r81(M, quad_[1], quad_[2]) <= r_81
    if signs[0] < 0:
        assert r81(M, quad_[1], quad_[2]) < r_81
