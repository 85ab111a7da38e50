"""Command.current_body_mps is the current the law used, after the estimate guard of eq. (27);
the raw estimate is Command.current_estimate_body_mps (issue 23, item 9)."""

import dataclasses

import numpy as np

from usbl_homing.controller import HomingController, Measurement
from usbl_homing.control.homing import homing_law, initial_free_direction, reference_velocity
from usbl_homing.scenario import load_scenario

Q_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _controller(estimate0, limit, current="observer"):
    sc = load_scenario("paper-2")  # V_d = 2 m/s, the observer
    gains = dataclasses.replace(sc.gains, current_limit=limit)
    return sc, HomingController(gains, sc.law_vehicle, sc.array, current, sc.k_obs,
                                current_estimate0=estimate0)


def test_guard_active_current_is_the_guarded_one():
    # |v̂_c(0)| = 1.9 m/s (below V_d = 2) against a limit of 0.675 V_d = 1.35 m/s
    raw = np.array([1.2, -1.0, 1.1])
    raw *= 1.9 / np.linalg.norm(raw)
    sc, ctl = _controller(raw, 0.675)
    cmd = ctl.step(Measurement.from_fix([300.0, 200.0, 100.0], [1.0, 0.0, 0.0],
                                        [0.0, 0.0, 0.0], Q_LEVEL), 0.1)
    limit = 0.675 * sc.gains.desired_speed
    assert cmd.current_guarded
    assert np.linalg.norm(cmd.current_body_mps) <= limit * (1 + 1e-12)
    # the guard scales onto the sphere |v_c| = limit, keeping the direction (eq. 27)
    np.testing.assert_allclose(cmd.current_body_mps, raw * limit / 1.9, rtol=1e-12)
    np.testing.assert_allclose(cmd.current_estimate_body_mps, raw, rtol=0, atol=0)


def test_guarded_current_is_what_the_law_used():
    """The same τ comes out of homing_law with the guarded current and the guard off."""
    raw = np.array([0.0, 1.8, 0.3])
    sc, ctl = _controller(raw, 0.5)
    e = np.array([-40.0, 250.0, 30.0])
    cmd = ctl.step(Measurement.from_fix(e, [1.5, 0.1, 0.0], [0.0, 0.0, 0.01], Q_LEVEL), 0.1)
    assert cmd.current_guarded
    rho = np.linalg.norm(e)
    # d20 at this first fix ("level", after eq. 7) on r1 = v_r^O / V_d with the used current
    Vd = ctl.gains.Vd
    r1 = reference_velocity(e / rho, cmd.current_body_mps, Vd)[0] / Vd
    d2 = initial_free_direction(r1, np.eye(3), True)
    tau = homing_law(e / rho, rho, np.array([1.5, 0.1, 0.0]), cmd.current_body_mps,
                     np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 0.01]), np.eye(3), d2,
                     Q_LEVEL, ctl.gains, ctl.vehicle, np.zeros(3), False, False)[0]
    np.testing.assert_allclose(cmd.tau, tau, rtol=1e-12, atol=1e-12)


def test_unguarded_current_is_the_estimate():
    raw = np.array([0.3, -0.2, 0.0])  # 0.36 m/s < 0.9 V_d
    _, ctl = _controller(raw, 0.9)
    cmd = ctl.step(Measurement.from_fix([300.0, 200.0, 100.0], [1.0, 0.0, 0.0],
                                        [0.0, 0.0, 0.0], Q_LEVEL), 0.1)
    assert not cmd.current_guarded
    np.testing.assert_array_equal(cmd.current_body_mps, raw)
    np.testing.assert_array_equal(cmd.current_estimate_body_mps, raw)
