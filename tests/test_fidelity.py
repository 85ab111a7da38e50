"""Issue 21: the load-time checks in front of the law and the construction of R_e, against
independent references: RK4's stability polynomial, the discrete closed loops of the sampled
law and observer (matrix exponential and the observer's own step), the simulated loop itself,
Appendix E integrated by scipy, scipy's expm and CubicSpline."""

import dataclasses
import tomllib
import warnings

import numpy as np
import pytest
import scipy.linalg
from scipy.interpolate import CubicSpline

from test_known_current import deviation_from_appendix_e
from test_time_varying_current import series_text
from usbl_homing import checks
from usbl_homing.control.homing import reference_velocity
from usbl_homing.control.observer import observer_step
from usbl_homing.rotations import rotmat_from_euler_zyx
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import ScenarioError, load_scenario, preset_text
from usbl_homing.engine.simulation import current_at, current_pieces
from usbl_homing.model.vehicle import ParameterError


def source(name, **edits):
    """A preset as a dict, with ``section__key = value`` edits."""
    data = tomllib.loads(preset_text(name))
    for path, value in edits.items():
        sec, key = path.split("__")
        data.setdefault(sec, {})[key] = value
    return data


def quiet_load(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_scenario(data)


# ---------------------------------------------------------------- item 1: d20 against r1

def r1_at_start(sc):
    """R_e's first column at t0, v_r^O / V_d of (20), written out from the geometry."""
    R0 = rotmat_from_euler_zyx(np.asarray(sc.euler0, float))
    e = R0.T @ (np.asarray(sc.target_ned) - np.asarray(sc.position0_ned))
    d = e / np.linalg.norm(e)
    v_c = R0.T @ np.asarray(sc.current_ned) if sc.current_mode == "known" else np.zeros(3)
    Vd = sc.gains.desired_speed
    # v_r^O = s d - v_c⊥ with s = sqrt(V_d² - |v_c⊥|²) (Appendix G)
    c_perp = v_c - (d @ v_c) * d
    r1 = (np.sqrt(Vd ** 2 - c_perp @ c_perp) * d - c_perp) / Vd
    np.testing.assert_allclose(r1, reference_velocity(d, v_c, Vd)[0] / Vd, atol=1e-15)
    return r1, d


def d20_at(sc, angle):
    r1, _ = r1_at_start(sc)
    perp = np.cross(r1, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    return (np.cos(angle) * r1 + np.sin(angle) * perp).tolist()


def test_d20_along_r1_with_a_current_is_refused():
    """With a current, r1 is 23.7° from d in paper-2-known: a d20 equal to r1 was accepted
    (checked against d) and R_e's second column came from rounding: max |z - App. E| = 1.16
    over 300 s. Now refused, naming the field, the angle, the limit and a vector that works."""
    data = source("paper-2-known", simulation__t_max_s=300.0)
    sc = load_scenario(data)
    r1, d = r1_at_start(sc)
    assert np.degrees(np.arccos(r1 @ d)) == pytest.approx(23.66, abs=0.01)
    data["initial"]["free_direction_body"] = r1.tolist()
    with pytest.raises(ScenarioError) as exc:
        simulate(load_scenario(data))
    msg = str(exc.value)
    assert msg.startswith("initial.free_direction_body: [") and "\n" not in msg
    assert "rad from the line of r1" in msg and "at least 1e-06 rad" in msg
    works = eval(msg.split("use e.g. ")[1].split(" (orthogonal")[0])  # the suggested vector
    data["initial"]["free_direction_body"] = works
    traj = simulate(load_scenario(data))
    assert deviation_from_appendix_e(traj, sc.gains) <= 1e-7


def test_d20_near_the_limit_keeps_appendix_e():
    """A d20 2e-6 rad from d (paper-1): the stored d2 was never made orthogonal to r1, so its
    RK4 error was amplified by 1/angle: 5.3e-5 from Appendix E (3.1e-6 at 1e-5 rad). Made
    orthogonal at t0, it follows Appendix E as the default d20 does (3.0e-8)."""
    sc = load_scenario(source("paper-1", simulation__t_max_s=300.0))
    for angle in (2e-6, 1e-5, 0.3):
        data = source("paper-1", simulation__t_max_s=300.0,
                      initial__free_direction_body=d20_at(sc, angle))
        traj = simulate(load_scenario(data))
        assert deviation_from_appendix_e(traj, sc.gains) <= 1e-7, angle
    data = source("paper-1", initial__free_direction_body=d20_at(sc, 0.5e-6))
    with pytest.raises(ScenarioError, match=r"initial.free_direction_body: .* 5e-07 rad from"):
        simulate(load_scenario(data))


def test_step_api_checks_d20_against_r1():
    from usbl_homing.controller import HomingController, Measurement
    from usbl_homing.engine.runner import loop_config
    from usbl_homing.model.usbl import measure
    sc = load_scenario("paper-2-known")
    e = np.array([300.0, 200.0, 100.0])
    d = e / np.linalg.norm(e)
    vc = np.array([0.0, -1.0, 0.0])  # NED = body at zero attitude
    r1 = reference_velocity(d, vc, 2.0)[0] / 2.0
    tdoa, rho = measure(e, loop_config(sc).usbl)
    m = Measurement(tdoa_s=tdoa, range_m=rho, velocity_water_mps=np.zeros(3),
                    angular_velocity_radps=np.zeros(3), attitude_quat=np.array([1.0, 0, 0, 0]),
                    current_ned_mps=vc)
    ctl = HomingController.from_scenario(dataclasses.replace(sc, free_direction0=r1))
    with pytest.raises(ParameterError, match=r"^free_direction: .* rad from the line of r1"):
        ctl.step(m, 0.1)
    # d itself is far from r1 here: accepted, and only its part orthogonal to r1 counts
    assert np.degrees(np.arccos(d @ r1)) > 20.0
    perp = d - (d @ r1) * r1
    taus = [HomingController.from_scenario(dataclasses.replace(sc, free_direction0=v)).step(
        m, 0.1).tau for v in (d, 7.0 * perp, perp + 1e3 * r1)]
    np.testing.assert_allclose(taus[1], taus[0], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(taus[2], taus[0], rtol=1e-9, atol=1e-6)


# ---------------------------------------------------------------- item 2: signs of M and J

def test_products_of_inertia_of_either_sign_are_accepted():
    """J with J13 = -2000 kg m² is positive definite (NPS AUV II's own products of inertia are
    negative): accepted as inertia_kgm2, as it was through the split keys."""
    J = [[4181.3, 0.0, -2000.0], [0.0, 50022.3, 0.0], [-2000.0, 0.0, 20874.1]]
    assert np.linalg.eigvalsh(J)[0] > 0
    whole = load_scenario(source("paper-1", vehicle__inertia_kgm2=J))
    np.testing.assert_array_equal(whole.vehicle.J, J)
    split = source("paper-1", vehicle__rigid_body_inertia_kgm2=J,
                   vehicle__added_inertia_kgm2=[0.0, 0.0, 0.0])
    split["vehicle"].pop("inertia_kgm2", None)
    np.testing.assert_array_equal(load_scenario(split).vehicle.J, J)
    M = [[6023.3, -50.0, 0.0], [-50.0, 9639.9, 0.0], [0.0, 0.0, 23755.3]]
    np.testing.assert_array_equal(load_scenario(source("paper-1", vehicle__mass_matrix_kg=M))
                                  .vehicle.M, M)


def test_an_indefinite_inertia_is_refused_naming_what_works():
    J = [[4181.3, 0.0, -20000.0], [0.0, 50022.3, 0.0], [-20000.0, 0.0, 20874.1]]
    smallest = np.linalg.eigvalsh(J)[0]
    assert smallest < 0
    with pytest.raises(ScenarioError) as exc:
        load_scenario(source("paper-1", vehicle__inertia_kgm2=J))
    msg = str(exc.value)
    assert msg.startswith("vehicle.inertia_kgm2: must be symmetric positive definite")
    assert f"{smallest:.6g}" in msg and "[4181.3, 50022.3, 20874.1], is" in msg
    with pytest.raises(ScenarioError, match="vehicle.inertia_kgm2: must be symmetric"):
        load_scenario(source("paper-1", vehicle__inertia_kgm2=[[1.0, 2.0, 0.0], [0.0, 9.0, 0.0],
                                                                [0.0, 0.0, 1.0]]))


# ---------------------------------------------------------------- item 3: RK4's region

def test_rk4_polynomial_and_its_limits():
    """R is RK4's growth factor: one step of ẋ = λx from scipy's reference is R(λh) x; the
    boundary is at 2.785 on the negative real axis and dips to 2.616 at 123° (57° from it)."""
    for z in (-0.3 + 0.2j, -2.0 + 1.5j, 0.5j):
        lam, h = z, 1.0
        k1 = lam
        k2 = lam * (1 + h * k1 / 2)
        k3 = lam * (1 + h * k2 / 2)
        k4 = lam * (1 + h * k3)
        assert checks.rk4_factor(z) == pytest.approx(1 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    assert checks.rk4_limit([-1.0]) == pytest.approx(2.78529, abs=1e-5)
    lim = checks.rk4_limit([np.exp(1j * np.radians(123.0))])
    assert lim == pytest.approx(2.6156, abs=1e-4)
    edge = lim * np.exp(1j * np.radians(123.0))
    assert abs(checks.rk4_factor(edge)) == pytest.approx(1, abs=1e-5)
    # the imaginary axis: |R(iy)|² = 1 - y⁶/72 + y⁸/576, stable up to y = √8
    assert checks.rk4_limit([1j]) == pytest.approx(np.sqrt(8.0), abs=1e-5)
    # a brute-force scan of the ray agrees
    angles = np.radians(np.arange(95.0, 180.0, 7.0))
    for a in angles:
        r = np.linspace(1e-3, 3.2, 32001)
        bad = np.abs(checks.rk4_factor(r * np.exp(1j * a))) > 1 + 1e-12
        assert checks.rk4_limit([np.exp(1j * a)]) == pytest.approx(r[np.argmax(bad)], abs=2e-4)


def test_matrix_exponential_is_scipys():
    rng = np.random.default_rng(5)
    for scale in (1e-3, 0.5, 3.0, 40.0):
        A = rng.normal(size=(9, 9)) * scale
        ref = scipy.linalg.expm(A)
        np.testing.assert_allclose(checks.expm(A), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(checks.rk4_matrix(np.diag([-0.5, 0.3])),
                               np.diag(checks.rk4_factor(np.array([-0.5, 0.3])).real))


def test_rk4_step_refused_on_a_complex_mode():
    """A non-symmetric K3 (positive definite) with eigenvalues 270 e^(±57°j): the z4 modes
    are at |λ| dt = 2.70 with dt = 0.01 s, 57° from the negative real axis, where RK4's
    region ends at 2.616. The old check (|λ| dt < 2.785 at every angle) accepted it; run, it
    diverges."""
    a, b = 270.0 * np.cos(np.radians(57.0)), 270.0 * np.sin(np.radians(57.0))
    K3 = [[a, -b, 0.0], [b, a, 0.0], [0.0, 0.0, 10.0]]
    data = source("paper-1", controller__K3=K3, simulation__t_max_s=20.0)
    sc0 = load_scenario("paper-1")
    lam = np.linalg.eigvals(checks.error_system_matrix(
        dataclasses.replace(sc0.gains, K3=np.array(K3))))
    assert np.max(np.abs(lam)) * 0.01 < checks.RK4_LIMIT
    assert np.max(np.abs(checks.rk4_factor(lam * 0.01))) > 1
    with pytest.raises(ScenarioError) as exc:
        load_scenario(data)
    msg = str(exc.value)
    assert msg.startswith("simulation.dt_s: controller.K2 and K3 (Appendix E) gives the "
                          "eigenvalue λ = -14"), msg
    assert "(on the ray 57° from the negative real axis): beyond RK4's stability limit 2.6" in msg
    limit = float(msg.split("use dt_s <= ")[1].split(" s")[0])
    assert limit == pytest.approx(checks.rk4_limit(lam), rel=2e-3)
    assert limit * np.max(np.abs(lam)) == pytest.approx(2.616, abs=3e-3)
    traj = simulate(dataclasses.replace(sc0, gains=dataclasses.replace(sc0.gains,
                                                                       K3=np.array(K3)),
                                        t_max=20.0))
    assert traj.summary()["status"] == "diverged"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ok = load_scenario(source("paper-1", controller__K3=K3, simulation__t_max_s=20.0,
                                  simulation__dt_s=0.0095, simulation__control_period_s=0.0095))
    assert simulate(ok).summary()["status"] == "timeout"  # stable at a step inside the region


# ---------------------------------------------------------------- item 3: the sampled loops

def sampled_paper1(K3, T, t_max):
    data = source("paper-1", controller__K3=K3, simulation__mode="sampled",
                  simulation__control_period_s=T, simulation__t_max_s=t_max)
    return data


def test_sampled_attitude_loop_refused_where_its_discrete_loop_is_unstable():
    """K2 = 0.0005, K3 = 0.1: λ = -0.050 ± 0.705j; the old check accepted T < 2.83 s. The
    discrete loop (the held torque, and d2 turned by the held ω_g) is stable only up to
    0.200 s; the loop times out 416-548 m away at T = 0.25-0.3 s (measured)."""
    K2, K3 = 0.0005 * np.eye(3), 0.1 * np.eye(3)
    lam = np.linalg.eigvals(checks.error_system_matrix(
        dataclasses.replace(load_scenario("paper-1").gains, K2=K2, K3=K3)))
    np.testing.assert_allclose(sorted(lam.imag)[-1], 0.7053, atol=1e-4)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(sampled_paper1([0.1, 0.1, 0.1], 0.3, 600.0))
    msg = str(exc.value)
    assert msg.startswith("simulation.control_period_s: controller.K2 = [0.0005, 0.0005, "
                          "0.0005] and controller.K3 = [0.1, 0.1, 0.1]: the held torque"), msg
    assert "spectral radius 1.006 > 1" in msg and "unstable beyond 0.2 s" in msg
    assert msg.endswith("use control_period_s = 0.2 s or less")
    load_scenario(sampled_paper1([0.1, 0.1, 0.1], 0.2, 600.0))


def z_envelope(traj, a, b):
    t = traj["t"]
    Z = traj.columns("z3_x", "z3_y", "z3_z", "z4_x", "z4_y", "z4_z")
    return float(np.max(np.abs(Z[(t >= a) & (t < b)])))


def test_sampled_law_limit_is_where_the_simulated_loop_turns_unstable():
    """The paper's gains (K3 = [10, 3, 15]): the discrete model puts the limit at 0.139 s
    (the old check: 2/15 = 0.133 s). The simulated loop (plant RK4 at 0.01 s, the law held)
    decays at 0.13 s as at 0.1 s (z halves every 20 s), and at 0.14 s grows to a limit
    cycle (0.28 -> 0.48)."""
    sc = load_scenario(sampled_paper1([10.0, 3.0, 15.0], 0.13, 80.0))
    limit = checks._largest_stable(
        lambda h: checks.sampled_radii(sc, h)["controller.K2"], 1.0)
    assert limit == pytest.approx(0.1392, abs=5e-4)
    stable = simulate(sc)
    assert z_envelope(stable, 60, 80) < 0.2 * z_envelope(stable, 0, 20)
    with pytest.raises(ScenarioError, match="control_period_s = 0.13 s or less"):
        load_scenario(sampled_paper1([10.0, 3.0, 15.0], 0.14, 80.0))
    unstable = simulate(dataclasses.replace(sc, control_period=0.14))
    assert z_envelope(unstable, 60, 80) > z_envelope(unstable, 20, 40) > 0.2


def test_sampled_observer_matrix_is_the_observer_step():
    """The discrete error map of the sampled observer equals what observer_step does to the
    errors (ω = 0, the true e moving by ė = -v_r - v_c), for stable and unstable periods."""
    rng = np.random.default_rng(2)
    for k_obs, T in ((10.0, 0.1), (0.9, 1.94), (0.5, 1.5), (2.5, 1.3)):
        v_r, v_c, e = np.array([2.0, 0.1, -0.2]), np.array([0.3, -1.0, 0.1]), rng.normal(size=3)
        xo = np.concatenate([e + rng.normal(size=3), v_c + rng.normal(size=3)])
        x1 = observer_step(xo, e, v_r, np.zeros(3), k_obs, T)
        E1, W1 = e - T * (v_r + v_c) - x1[0:3], v_c - x1[3:6]
        P = checks.sampled_observer_matrix(k_obs, T)
        for i in range(3):
            np.testing.assert_allclose(P @ [e[i] - xo[i], v_c[i] - xo[3 + i]], [E1[i], W1[i]],
                                       rtol=0, atol=1e-12)


def test_sampled_observer_refused_where_its_discrete_loop_is_unstable():
    """k_obs = 0.5 at T = 1.5 s: k_obs T = 0.75 was accepted; the discrete observer's
    spectral radius is 1.007 (stable up to 1.356 s)."""
    data = source("paper-2", observer__k_obs=0.5, simulation__mode="sampled",
                  simulation__control_period_s=1.5, controller__K3=[1.0, 1.0, 1.0],
                  simulation__t_max_s=300.0)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(data)
    msg = str(exc.value)
    assert msg.startswith("simulation.control_period_s: observer.k_obs = 0.5: the observer "
                          "stepped at each fix sampled every 1.5 s has a discrete closed loop "
                          "of spectral radius 1.007"), msg
    assert msg.endswith("use control_period_s = 1.35 s or less")
    data["simulation"]["control_period_s"] = 1.35
    load_scenario(data)  # the suggested period is accepted
    assert checks.spectral_radius(checks.sampled_observer_matrix(0.5, 1.35)) < 1


# ---------------------------------------------------------------- item 4: the cubic's ends

SHARP_TIMES = [0.0, 60.0, 120.0, 160.0]
SHARP = [[0.0, -1.0, 0.0], [0.2, -1.0, 0.0], [0.2, -0.9, 0.1], [1.0, -0.9, 0.1]]


def test_cubic_current_is_c2_into_and_out_of_its_held_ends():
    """scipy's clamped spline between the samples; past the ends v_c, v̇_c and v̈_c are
    continuous (v̈_c jumped by the spline's m at the end samples) and, one end segment
    later, held at the sample."""
    spline = CubicSpline(SHARP_TIMES, SHARP, bc_type="clamped")
    table = current_pieces(np.column_stack([SHARP_TIMES, SHARP]), "cubic")
    for t in np.linspace(0.0, 160.0, 97)[:-1]:
        c, c1, c2 = current_at(t, table)
        np.testing.assert_allclose(c, spline(t), atol=1e-13)
        np.testing.assert_allclose(c1, spline(t, 1), atol=1e-15)
        np.testing.assert_allclose(c2, spline(t, 2), atol=1e-16)
    eps = 1e-6  # the left limits from a first-order Taylor step back
    for t in table[:, 0]:
        (c, c1, c2), (c_, c1_, c2_) = current_at(t - eps, table), current_at(t, table)
        np.testing.assert_allclose(c, c_ - eps * c1_, rtol=0, atol=1e-14)
        np.testing.assert_allclose(c1, c1_ - eps * c2_, rtol=0, atol=1e-14)
        np.testing.assert_allclose(c2, c2_, rtol=0, atol=1e-9)  # v̈_c jumped by 2.1e-3
    np.testing.assert_allclose(current_at(160.0, table)[2], spline(160.0, 2), atol=1e-16)
    assert np.linalg.norm(spline(160.0, 2)) > 2e-3  # the jump the held end used to make
    for t, end in ((-60.0, 0), (-1e3, 0), (200.0, -1), (1e4, -1)):
        c, c1, c2 = current_at(t, table)
        np.testing.assert_array_equal(c, SHARP[end])
        assert not np.any(c1) and not np.any(c2)


def test_cubic_current_run_past_its_last_sample_follows_appendix_e():
    """|v̈_c| = 2.1e-3 m/s³ at the last sample: RK4 stepping across the old jump of v̈_c
    moved z by 1.8e-6 (predicted dt |v̈_c| / (6 V_d) = 1.7e-6); with the C² end, 5.9e-8."""
    sc = load_scenario(tomllib.loads(series_text("paper-2-known", times=SHARP_TIMES,
                                                 velocities=SHARP, t_max=300.0)))
    traj = simulate(sc)
    assert deviation_from_appendix_e(traj, sc.gains) <= 1e-7


# ---------------------------------------------------------------- the step API on plant (2)

def plant2_rk4(x, tau, dt, veh):
    """One RK4 step of the paper's plant, written from (1)-(2) with W = B (g_v = 0):
    ṗ = R v, q̇ = ½ q ⊗ (0, ω), M v̇ = -S(ω)Mv - D_v(v)v + [τ_u, 0, 0],
    J ω̇ = -S(v)Mv - S(ω)Jω - D_ω(ω)ω - S(r_B)Rᵀ[0, 0, B] + u_ω;
    x = [p, q (w, x, y, z), v, ω]."""
    M, J, lin, quad, r_B, B = veh.M, veh.J, veh.linear_damping, veh.quadratic_damping, \
        veh.r_B, veh.buoyancy_N

    def rot(q):
        w, a, b, c = q / np.linalg.norm(q)
        return np.array([[1 - 2 * (b * b + c * c), 2 * (a * b - w * c), 2 * (a * c + w * b)],
                         [2 * (a * b + w * c), 1 - 2 * (a * a + c * c), 2 * (b * c - w * a)],
                         [2 * (a * c - w * b), 2 * (b * c + w * a), 1 - 2 * (a * a + b * b)]])

    def f(x):
        q, v, w = x[3:7], x[7:10], x[10:13]
        R = rot(q)
        qdot = 0.5 * np.array([-q[1:] @ w, *(q[0] * w + np.cross(q[1:], w))])
        vdot = np.linalg.solve(M, -np.cross(w, M @ v) - (lin[0:3] + quad[0:3] * np.abs(v)) * v
                               + np.array([tau[0], 0.0, 0.0]))
        wdot = np.linalg.solve(J, -np.cross(v, M @ v) - np.cross(w, J @ w)
                               - (lin[3:6] + quad[3:6] * np.abs(w)) * w
                               - np.cross(r_B, R.T @ np.array([0.0, 0.0, B])) + tau[1:4])
        return np.concatenate([R @ v, qdot, vdot, wdot])
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x[3:7] /= np.linalg.norm(x[3:7])
    return x


def step_api_deviation(T, t_end):
    """HomingController.step every T on plant2_rk4 (the command held over T), noise-free
    plane-wave fixes; max |z - Appendix E| (scipy, from the first z) over [0, t_end]."""
    from scipy.integrate import solve_ivp
    from test_known_current import appendix_e_rhs
    from usbl_homing.controller import HomingController, Measurement
    from usbl_homing.engine.runner import initial_state, loop_config
    from usbl_homing.model.usbl import measure
    sc = load_scenario("paper-1")
    assert sc.vehicle.weight_N == sc.vehicle.buoyancy_N
    cfg = loop_config(sc)
    ctl = HomingController.from_scenario(sc)
    x = initial_state(sc, cfg)[0:13].copy()
    zs = []
    n = int(round(t_end / T))
    for _ in range(n + 1):
        w, a, b, c = x[3:7]
        R = np.array([[1 - 2 * (b * b + c * c), 2 * (a * b - w * c), 2 * (a * c + w * b)],
                      [2 * (a * b + w * c), 1 - 2 * (a * a + c * c), 2 * (b * c - w * a)],
                      [2 * (a * c - w * b), 2 * (b * c + w * a), 1 - 2 * (a * a + b * b)]])
        tdoa, rho = measure(R.T @ (sc.target_ned - x[0:3]), cfg.usbl)
        cmd = ctl.step(Measurement(tdoa, rho, x[7:10], x[10:13], x[3:7], np.zeros(3)), T)
        zs.append(cmd.z)
        x = plant2_rk4(x, cmd.tau, T, sc.vehicle)
    Z = np.array(zs)
    t = np.arange(n + 1) * T
    g = sc.gains
    sol = solve_ivp(appendix_e_rhs(np.asarray(g.K2), np.asarray(g.K3), g.k1), (0.0, t[-1]),
                    Z[0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-14)
    return float(np.max(np.abs(sol.y.T - Z)))


def test_step_api_on_an_independent_plant_follows_appendix_e_as_T_shrinks():
    """The step API flies plant (2) integrated here (not the package's plant): z follows
    Appendix E up to the zero-order hold's first-order error, which halves with T: 7.0e-4 at
    100 Hz and 3.4e-4 at 200 Hz over the first 30 s (the same over 100 s; the simulator's
    sampled mode at 100 Hz: 6.2e-4 over the whole run)."""
    coarse = step_api_deviation(0.01, 30.0)
    fine = step_api_deviation(0.005, 30.0)
    assert coarse < 2e-3
    assert coarse / fine == pytest.approx(2.0, rel=0.15)
