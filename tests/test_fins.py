"""Fins and propeller (plant_full.allocate / move_fins / applied_for_log): the moment the law
gets is the fins' lift, ∝ u² and bounded by the fin angle, the fins move at a bounded rate,
and the log carries what was applied. Reference numbers are typed in from the sources
(Prestero 2001 Table C.10; Healey & Lienard 1993 via MSS npsauv.m)."""

import tomllib

import numpy as np
import pytest

from usbl_homing.model.plant_full import (ACT_FINS, FIN_NAMES, allocate, applied_for_log, move_fins,
                                    preset_full_model)
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import ScenarioError, load_scenario, preset_text

REMUS_N_DR, REMUS_M_DS, REMUS_Y_DR, REMUS_Z_DS = -6.15, -6.15, 9.64, -9.64  # Prestero C.10
R2_NPS = 0.5 * 1025.0 * 5.3 ** 2
R3_NPS = 0.5 * 1025.0 * 5.3 ** 3


def fins_of(name):
    fm = preset_full_model(name)
    return fm, fm.arrays(), fm.actuator_arrays(ACT_FINS)


def applied(fa, act, tau, u):
    """Allocate τ at surge speed u, put the fins at their commands, and return
    (generalized force of the actuators, fin angles)."""
    x = np.zeros(13)
    x[3] = 1.0
    x[7] = u
    tau6, cmd, out = np.zeros(6), np.zeros(4), np.zeros(6)
    allocate(np.asarray(tau, float), u, act, tau6, cmd)
    applied_for_log(x, tau6, cmd, False, fa, out)
    return out, cmd


def test_remus_moments_within_fin_authority_are_delivered():
    """Below the fin limit the allocation inverts Prestero's fin lift: N = N_uudr u² δ_r =
    τ_r, M = M_uuds u² δ_s = τ_q, with the side and heave forces the fins bring along."""
    fm, fa, act = fins_of("remus100")
    u = 1.5
    out, cmd = applied(fa, act, [5.0, 0.0, 2.0, -3.0], u)
    assert out[5] == pytest.approx(-3.0, rel=1e-12)
    assert out[4] == pytest.approx(2.0, rel=1e-12)
    assert cmd[0] == pytest.approx(-3.0 / (REMUS_N_DR * u * u), rel=1e-12)
    assert out[1] == pytest.approx(REMUS_Y_DR * u * u * cmd[0], rel=1e-12)
    assert out[2] == pytest.approx(REMUS_Z_DS * u * u * cmd[1], rel=1e-12)
    assert out[0] == pytest.approx(5.0)
    assert out[3] == pytest.approx(-0.14067 * 5.0)  # Prestero K_prop / X_prop = -0.543 / 3.86


@pytest.mark.parametrize("u", [0.25, 0.5, 1.0, 2.0])
def test_available_moment_grows_with_u_squared_and_is_bounded_by_the_fin_angle(u):
    fm, fa, act = fins_of("remus100")
    delta_max = np.deg2rad(20.0)  # MSS remus100.m delta_max
    out, cmd = applied(fa, act, [0.0, 0.0, 1e3, 1e3], u)
    assert cmd[0] == pytest.approx(-delta_max) and cmd[1] == pytest.approx(-delta_max)
    assert out[5] == pytest.approx(-REMUS_N_DR * u * u * delta_max, rel=1e-12)
    assert out[4] == pytest.approx(-REMUS_M_DS * u * u * delta_max, rel=1e-12)


def test_no_moment_at_rest():
    for name in ("remus100", "npsauv2"):
        fm, fa, act = fins_of(name)
        out, cmd = applied(fa, act, [0.0, 50.0, 500.0, -500.0], 0.0)
        np.testing.assert_array_equal(out[1:], 0.0)
        assert np.all(np.abs(cmd) <= act.max_angle + 1e-15)


def test_nps_pitch_uses_stern_and_ganged_bow_planes_and_thrust_limit_is_the_propellers():
    """NPS: pitch moment r3 u² (M_δs δ_s + 2 M_δb δ_b) with δ_b = -δ_s; the thrust is capped
    at the 1500 rpm propeller's r2 C_d0 (0.012 n)² (npsauv.m)."""
    fm, fa, act = fins_of("npsauv2")
    u = 2.0
    out, cmd = applied(fa, act, [1e4, 0.0, 1000.0, 0.0], u)
    assert cmd[2] == pytest.approx(-cmd[1])
    assert out[4] == pytest.approx(1000.0, rel=1e-12)
    assert cmd[1] == pytest.approx(1000.0 / (R3_NPS * u * u * (-4.1e-2 - 2 * 3.5e-3)),
                                   rel=1e-12)
    assert out[2] == pytest.approx(R2_NPS * u * u * (-7.3e-2 * cmd[1] - 2 * 1.3e-2 * cmd[2]),
                                   rel=1e-12)
    n = 1500 * 2 * np.pi / 60
    assert out[0] == pytest.approx(R2_NPS * 0.00385 * (0.012 * n) ** 2 + (
        R2_NPS * u * u * (-1.0e-2 * cmd[1] ** 2)), rel=1e-12)  # thrust + X_δsδs stern drag


def test_roll_deflection_gets_what_the_stern_planes_leave():
    fm, fa, act = fins_of("remus100")
    _, cmd = applied(fa, act, [0.0, 1e3, 1e3, 0.0], 1.0)
    assert abs(cmd[1]) == pytest.approx(act.max_angle)
    assert cmd[3] == 0.0
    _, cmd = applied(fa, act, [0.0, 1e3, 1.0, 0.0], 1.0)
    assert abs(cmd[1]) + abs(cmd[3]) == pytest.approx(act.max_angle)


def test_fins_move_at_most_the_rate_limit():
    fm, fa, act = fins_of("remus100")
    rate = np.deg2rad(30.0)
    dt = 0.01
    fins, cmd = np.zeros(4), np.array([0.3, -0.1, 0.0, 0.05])
    for k in range(1, 200):
        move_fins(fins, cmd, dt, act)
        np.testing.assert_allclose(fins, np.sign(cmd) * np.minimum(np.abs(cmd), k * rate * dt),
                                   rtol=1e-12, atol=1e-15)


def scenario(name, **tables):
    data = tomllib.loads(preset_text(name))
    for key, val in tables.items():
        data.setdefault(key, {}).update(val)
    return load_scenario(data, name=name)


def test_closed_loop_log_carries_fins_within_their_limits():
    sc = scenario("monte-carlo", plant={"model": "full"}, actuators={"model": "fins"},
                  uncertainty={"fraction": 0.0}, simulation={"t_max_s": 60.0, "log_every": 1})
    tr = simulate(sc, seed=2)
    fins = tr.columns(*FIN_NAMES)
    lim = np.deg2rad(20.0)
    assert np.abs(fins).max() <= lim + 1e-12
    assert np.abs(fins).max() > 0.5 * lim  # the law did ask for fin
    step = np.diff(fins, axis=0)
    assert np.abs(step).max() <= np.deg2rad(30.0) * sc.dt * (1 + 1e-9)
    np.testing.assert_allclose(tr["fin_bow"], -tr["fin_stern"])
    # applied yaw moment from the logged rudder angle and speed, Healey's N_δr
    u = tr["ur"]
    N = R3_NPS * -1.3e-2 * u * u * tr["fin_rudder"]
    np.testing.assert_allclose(tr["tau_applied_r"], N, rtol=1e-9, atol=1e-9)
    # at t = 0 the vehicle is at rest: the law commands torque, the fins give none
    assert abs(tr["tau_r"][0]) + abs(tr["tau_q"][0]) > 0
    assert tr["tau_applied_r"][0] == 0.0 and tr["tau_applied_q"][0] == 0.0


def test_scenario_errors_name_the_field():
    with pytest.raises(ScenarioError, match=r"actuators\.model: \"fins\" needs plant\.model"):
        scenario("monte-carlo", actuators={"model": "fins"})
    with pytest.raises(ScenarioError, match=r"actuators\.model: \"fins\" needs simulation"):
        scenario("paper-1", plant={"model": "full"}, actuators={"model": "fins"})
    with pytest.raises(ScenarioError, match=r"actuators\.fin_max_angle_deg: must be > 0"):
        scenario("monte-carlo", plant={"model": "full"}, uncertainty={"fraction": 0.0},
                 actuators={"model": "fins", "fin_max_angle_deg": -1.0})
    with pytest.raises(ScenarioError, match=r"actuators\.model: must be one of"):
        scenario("monte-carlo", actuators={"model": "magic"})
    sc = scenario("monte-carlo", plant={"model": "full"}, uncertainty={"fraction": 0.0},
                  actuators={"model": "fins", "fin_max_angle_deg": 15.0,
                             "fin_max_rate_degps": 10.0})
    assert sc.plant.fin_max_angle == pytest.approx(np.deg2rad(15.0))
    assert sc.plant.fin_max_rate == pytest.approx(np.deg2rad(10.0))


def test_gym_env_refuses_a_full_plant():
    """The Gymnasium env steps the reduced plant itself: a full plant is refused, not
    silently replaced."""
    pytest.importorskip("gymnasium")
    from usbl_homing.gym import HomingEnv
    sc = scenario("monte-carlo", plant={"model": "full"}, uncertainty={"fraction": 0.0})
    with pytest.raises(ValueError, match=r"plant\.model must be \"reduced\""):
        HomingEnv(sc)
