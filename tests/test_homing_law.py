"""The homing law's pieces: ω̇_d against finite differences, v_r^O (Sec. V-A, App. G),
ω_l (eq. 5 / App. H), the estimate guard, and the step API against the simulator."""

import dataclasses

import numpy as np
import pytest

from conftest import user_loop, variant
from usbl_homing.controller import HomingController, Measurement
from usbl_homing.control.homing import (frame_E, guard_current, homing_law, reference_velocity,
                                reference_velocity_frame_E)
from usbl_homing.rotations import quat_to_rotmat
from usbl_homing.engine.runner import initial_state, loop_config, simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.simulation import law_current, rk4_closed_loop, sense
from usbl_homing.model.usbl import measure


def random_unit(rng):
    x = rng.normal(size=3)
    return x / np.linalg.norm(x)


def omega_d_and_rate(X, q_ref, cfg):
    R, e, d, rho, v_r, omega = sense(X, cfg.target, cfg.usbl)
    v_c, c_rate, c_accel, guard = law_current(0.0, X, R, omega, e, cfg)
    out = homing_law(d, rho, v_r, np.array(v_c), np.array(c_rate), np.array(c_accel), omega, R,
                     X[13:16], q_ref, cfg.gains, cfg.veh_law, np.zeros(3), False, guard)
    return out[5], out[6], out[2]


@pytest.mark.parametrize("current", ["none", "known"])
def test_omega_d_dot_matches_finite_difference(current, rng):
    """The analytic time derivative of ω_d (which the paper omits) equals a central difference
    of ω_d along the closed loop, at random states with sway, heave and fast turns."""
    base = load_scenario("close-range")
    for trial in range(6):
        vc = rng.normal(size=3) * 0.5 if current == "known" else np.zeros(3)
        sc = dataclasses.replace(
            base, current_ned=vc, current_mode=current,
            position0_ned=rng.uniform(-40, 40, 3), target_ned=np.array([0.0, 0.0, 60.0]),
            euler0=rng.uniform(-0.5, 0.5, 3) * [1, 1, 6],
            velocity0_body=rng.normal(size=3) * [1.0, 0.4, 0.4],
            rate0_body=rng.normal(size=3) * 0.1)
        cfg = loop_config(sc)
        X = initial_state(sc, cfg)
        # Start from a state the loop has reached, not only the initial one.
        q_ref = omega_d_and_rate(X, np.array([1.0, 0, 0, 0]), cfg)[2]
        for _ in range(50):
            X = rk4_closed_loop(0.0, X, q_ref, 0.01, cfg)
            q_ref = omega_d_and_rate(X, q_ref, cfg)[2]
        wd, wd_dot, _ = omega_d_and_rate(X, q_ref, cfg)
        h = 1e-4
        wp = omega_d_and_rate(rk4_closed_loop(0.0, X, q_ref, h, cfg), q_ref, cfg)[0]
        wm = omega_d_and_rate(rk4_closed_loop(0.0, X, q_ref, -h, cfg), q_ref, cfg)[0]
        fd = (wp - wm) / (2 * h)
        np.testing.assert_allclose(wd_dot, fd, rtol=1e-5, atol=1e-8 * (1 + np.abs(fd).max()))
        assert np.linalg.norm(wd_dot) > 1e-4  # not a trivially still state


def test_reference_velocity_properties(rng):
    """For random d and |v_c| < V_d: v_r^O + v_c ∥ d, |v_r^O| = V_d, and the first component
    of ᴱ(v_r^O) is positive (Appendix G); the {E}-frame construction agrees."""
    for _ in range(500):
        Vd = rng.uniform(0.5, 3.0)
        d = random_unit(rng)
        v_c = random_unit(rng) * rng.uniform(0, 0.999) * Vd
        vro, s, _ = reference_velocity(d, v_c, Vd)
        total = vro + v_c
        assert np.linalg.norm(np.cross(total, d)) <= 1e-12 * Vd
        assert total @ d > 0
        assert np.linalg.norm(vro) == pytest.approx(Vd, rel=1e-12)
        E = frame_E(d)
        np.testing.assert_allclose(E.T @ E, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(E[:, 0], d, atol=1e-15)
        assert (E.T @ vro)[0] > 0
        np.testing.assert_allclose(reference_velocity_frame_E(d, v_c, Vd), vro, atol=1e-10)


def test_frame_E_special_cases():
    np.testing.assert_array_equal(frame_E(np.array([1.0, 0, 0])), np.eye(3))
    np.testing.assert_array_equal(frame_E(np.array([-1.0, 0, 0])), np.diag([-1.0, 1, -1]))
    vc = np.array([0.3, -0.4, 0.2])
    for d in (np.array([1.0, 0, 0]), np.array([-1.0, 0, 0])):
        np.testing.assert_allclose(reference_velocity_frame_E(d, vc, 2.0),
                                   reference_velocity(d, vc, 2.0)[0], atol=1e-14)


def test_without_current_the_law_is_section_iv(rng):
    """With v_c = 0: ω_l of Appendix H is v × d / ρ (eq. 5), and R_e [1,0,0]ᵀ = d (eq. 6)."""
    sc = load_scenario("paper-1")
    cfg = loop_config(sc)
    for _ in range(100):
        d = random_unit(rng)
        rho = rng.uniform(5, 1000)
        v = rng.normal(size=3)
        omega = rng.normal(size=3) * 0.1
        d2 = np.cross(d, random_unit(rng))
        out = homing_law(d, rho, v, np.zeros(3), np.zeros(3), np.zeros(3), omega, np.eye(3), d2,
                         np.array([1.0, 0, 0, 0]), cfg.gains, cfg.veh_law, np.zeros(3), False,
                         False)
        omega_g, q, z = out[1], out[2], out[3]
        np.testing.assert_allclose(omega_g + omega, np.cross(v, d) / rho, atol=1e-13)
        np.testing.assert_allclose(quat_to_rotmat(q)[:, 0], d, atol=1e-12)
        # z4 = ω - ω_d and ω_d = K2 z3 + ω_l (12).
        np.testing.assert_allclose(z[5:8], omega - (sc.gains.K2 @ z[2:5] + omega_g + omega),
                                   atol=1e-13)


def test_estimate_guard_keeps_output_finite(rng):
    """An estimate with |v̂_c| >= V_d (a transient, noise) is scaled back to current_limit V_d
    along its own direction; the law's output stays finite."""
    sc = load_scenario("paper-1")
    cfg = loop_config(sc)
    Vd, lim = sc.gains.desired_speed, sc.gains.current_limit
    for scale in (1.0, 1.5, 10.0, 1e6):
        v_c = random_unit(rng) * Vd * scale
        vc_dot = rng.normal(size=3)
        used, used_dot, guarded = guard_current(v_c, vc_dot, Vd, lim)
        assert guarded
        np.testing.assert_allclose(used, lim * Vd * v_c / np.linalg.norm(v_c), rtol=1e-12)
        assert abs(used_dot @ used) <= 1e-9 * np.linalg.norm(used_dot) * Vd
        out = homing_law(random_unit(rng), 100.0, np.array([1.5, 0.1, 0.0]), v_c, vc_dot,
                         np.zeros(3), np.zeros(3), np.eye(3), random_unit(rng),
                         np.array([1.0, 0, 0, 0]), cfg.gains, cfg.veh_law, np.zeros(3), False,
                         True)
        assert out[7] and np.all(np.isfinite(out[0])) and np.isfinite(out[4])
    # Below the limit nothing changes.
    v_c = np.array([0.5, 0.2, 0.0])
    used, _, guarded = guard_current(v_c, np.zeros(3), Vd, lim)
    assert not guarded and np.array_equal(used, v_c)


def test_step_api_reproduces_the_sampled_simulator():
    """A user's own loop (plant RK4 + HomingController.step at 10 Hz) gives the compiled
    simulator's sampled-mode run."""
    sc = variant("close-range", mode="sampled", control_period=0.1, t_max=20.0, log_every=10)
    traj = simulate(sc)
    taus, x = user_loop(sc, 200, fix_every=1)
    np.testing.assert_allclose(taus, traj.columns("tau_u", "tau_p", "tau_q",
                                                            "tau_r")[:200], rtol=1e-10,
                               atol=1e-9)
    assert not traj.reached and traj.steps == 2000
    np.testing.assert_allclose(x, traj.final_state[0:13], rtol=1e-10, atol=1e-9)


def test_continuous_form_matches_simulator_derivative():
    sc = load_scenario("close-range")
    cfg = loop_config(sc)
    X = initial_state(sc, cfg)
    ctl = HomingController.from_scenario(sc)
    R = quat_to_rotmat(X[3:7])
    delta, rho_a = measure(R.T @ (sc.target_ned - X[0:3]), cfg.usbl)
    cmd, dstate = ctl.derivative(Measurement(delta, rho_a, X[7:10], X[10:13], X[3:7]))
    from usbl_homing.engine.simulation import closed_loop_derivative
    dX = closed_loop_derivative(0.0, X, np.array([1.0, 0, 0, 0]), cfg)
    np.testing.assert_allclose(dstate[0:3], dX[13:16], rtol=1e-12, atol=1e-15)
    assert np.linalg.norm(dstate[0:3]) > 0


@pytest.mark.parametrize("current", ["observer", "known"])
def test_step_api_with_sparse_fixes_reproduces_the_simulator(current):
    """Fixes at 1 Hz, law at 10 Hz: between fixes the controller runs on its prediction ê,
    exactly as the simulator's sampled mode with usbl.ping_period_s = 1."""
    base = variant("paper-2", mode="sampled", control_period=0.1, t_max=30.0, log_every=10,
                   current_mode=current)
    sc = dataclasses.replace(base, realism=dataclasses.replace(base.realism, ping_period=1.0))
    traj = simulate(sc)
    taus, x = user_loop(sc, 300, fix_every=10)
    np.testing.assert_allclose(taus, traj.columns("tau_u", "tau_p", "tau_q",
                                                            "tau_r")[:300], rtol=1e-9,
                               atol=1e-8)
    assert traj.summary()["usbl_fixes"]["used"] == 31  # t = 0, 1, ..., 30 s
    np.testing.assert_allclose(x, traj.final_state[0:13], rtol=1e-9, atol=1e-8)


def test_omega_d_dot_matches_finite_difference_in_a_time_varying_current(rng):
    """As above with a known current that varies in NED (a cubic series, |ċ| up to 1e-2 m/s²,
    |c̈| up to 6e-4 m/s³): ω̇_d uses the current's rate and acceleration (H8)-(H11), and the
    central difference runs the closed loop in time, current included."""
    from usbl_homing.scenario import CurrentModel
    base = load_scenario("close-range")
    times = np.array([0.0, 20.0, 45.0, 70.0, 100.0])
    vels = np.array([[0.3, -0.6, 0.0], [0.6, -0.2, 0.1], [0.1, 0.4, -0.1], [-0.4, 0.3, 0.05],
                     [-0.2, -0.3, 0.0]])
    current = CurrentModel(model="series", mean_ned=vels[0], times_s=times, velocities_ned=vels,
                           interpolation="cubic")

    def at(t, X, q_ref, cfg):
        R, e, d, rho, v_r, omega = sense(X, cfg.target, cfg.usbl)
        v_c, c_rate, c_accel, guard = law_current(t, X, R, omega, e, cfg)
        assert np.linalg.norm(c_accel) > 0
        out = homing_law(d, rho, v_r, np.array(v_c), np.array(c_rate), np.array(c_accel),
                         omega, R, X[13:16], q_ref, cfg.gains, cfg.veh_law, np.zeros(3), False,
                         guard)
        return out[5], out[6], out[2]
    for trial in range(4):
        sc = dataclasses.replace(
            base, current=current, current_ned=vels[0], current_mode="known",
            position0_ned=rng.uniform(-40, 40, 3), target_ned=np.array([0.0, 0.0, 60.0]),
            euler0=rng.uniform(-0.5, 0.5, 3) * [1, 1, 6],
            velocity0_body=rng.normal(size=3) * [1.0, 0.4, 0.4],
            rate0_body=rng.normal(size=3) * 0.1)
        cfg = loop_config(sc)
        X = initial_state(sc, cfg)
        t = 0.0
        q_ref = at(t, X, np.array([1.0, 0, 0, 0]), cfg)[2]
        for _ in range(50 + 300 * trial):  # into the spline: t = 0.5, 3.5, 6.5, 9.5 s
            X = rk4_closed_loop(t, X, q_ref, 0.01, cfg)
            t += 0.01
            q_ref = at(t, X, q_ref, cfg)[2]
        wd, wd_dot, _ = at(t, X, q_ref, cfg)
        h = 1e-4
        wp = at(t + h, rk4_closed_loop(t, X, q_ref, h, cfg), q_ref, cfg)[0]
        wm = at(t - h, rk4_closed_loop(t, X, q_ref, -h, cfg), q_ref, cfg)[0]
        fd = (wp - wm) / (2 * h)
        np.testing.assert_allclose(wd_dot, fd, rtol=1e-5, atol=1e-8 * (1 + np.abs(fd).max()))
        # the current's own terms matter here: without them ω̇_d would miss the difference
        R, e, d, rho, v_r, omega = sense(X, cfg.target, cfg.usbl)
        v_c = law_current(t, X, R, omega, e, cfg)[0]
        frozen = homing_law(d, rho, v_r, np.array(v_c), np.zeros(3), np.zeros(3), omega, R,
                            X[13:16], q_ref, cfg.gains, cfg.veh_law, np.zeros(3), False,
                            False)[6]
        assert np.linalg.norm(frozen - fd) > 100 * np.linalg.norm(wd_dot - fd)
