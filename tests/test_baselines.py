"""Baseline laws (baselines.py): they arrive in paper-1's conditions, and each shows its
textbook property against a closed form; the gain rule places the poles it says; bad input
is refused naming the field."""

import tomllib

import numpy as np
import pytest
from scipy.linalg import expm

from usbl_homing.baselines import LAWS, design_gains
from usbl_homing.runner import simulate
from usbl_homing.scenario import ScenarioError, load_scenario, preset_text

BASELINES = [law for law in LAWS if law != "batista2009"]


def paper1_sampled(law, t_max=None, **changes):
    """paper-1 in sampled mode at 10 Hz (the baselines' conditions), with ``law``; changes:
    section -> dict of keys to set."""
    d = tomllib.loads(preset_text("paper-1"))
    d["name"] = "paper-1"
    d["controller"]["law"] = law
    d["simulation"].update(mode="sampled", control_period_s=0.1)
    if t_max is not None:
        d["simulation"]["t_max_s"] = t_max
    for section, keys in changes.items():
        d.setdefault(section, {}).update(keys)
    return d


@pytest.mark.parametrize("law", BASELINES)
def test_each_baseline_arrives_in_paper1(law):
    sc = load_scenario(paper1_sampled(law))
    traj = simulate(sc)
    s = traj.summary()
    assert s["reached"]
    assert s["final_true_range_m"] < sc.stop_radius
    assert 400.0 < s["t_final"] < 500.0  # the 830 m line at about V_d = 2 m/s


def test_explicit_batista2009_is_the_default_bit_for_bit():
    d = paper1_sampled("batista2009", t_max=60.0)
    a = simulate(load_scenario(d))
    del d["controller"]["law"]
    b = simulate(load_scenario(d))
    assert np.array_equal(a.data, b.data) and np.array_equal(a.metrics, b.metrics)


def heading_loop_matrix(sc):
    """The designed heading loop J ψ̈ + N_r ψ̇ = -K_p ψ̃ - K_d ψ̇ - K_i ∫ψ̃ on [∫ψ̃, ψ̃, ψ̇]."""
    g = sc.baseline
    J, N_r = sc.law_vehicle.J[2, 2], sc.law_vehicle.linear_damping[5]
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
                     [-g.heading_ki / J, -g.heading_kp / J, -(N_r + g.heading_kd) / J]])


def test_gain_rule_places_the_documented_poles():
    sc = load_scenario(paper1_sampled("pure-pursuit"))
    veh = sc.law_vehicle
    w = veh.linear_damping[5] / veh.J[2, 2]  # ω_n = 1/T_r
    # PID pole placement with ζ = 1: s³ + 2ω s² + ω² s + ω³/10.
    expected = np.roots([1.0, 2.0 * w, w * w, w ** 3 / 10.0])
    got = np.linalg.eigvals(heading_loop_matrix(sc))
    assert np.allclose(np.sort_complex(got), np.sort_complex(expected), rtol=1e-9)
    # Surge PI: m s² + (d + K_p) s + K_i with a double pole at -d/m (d linearised at V_d).
    m, d = veh.M[0, 0], veh.linear_damping[0] + 2 * veh.quadratic_damping[0] * 2.0
    poles = np.roots([m, d + sc.baseline.surge_kp, sc.baseline.surge_ki])
    assert np.allclose(poles, -d / m, rtol=1e-6)
    # Pitch: the restoring moment B z_BG is part of the spring.
    k = -veh.buoyancy_N * veh.r_B[2]
    wq = veh.linear_damping[4] / veh.J[1, 1]
    assert sc.baseline.pitch_kp == pytest.approx(veh.J[1, 1] * wq * wq - k, rel=1e-12)


def test_gain_rule_caps_the_bandwidth_at_a_twentieth_of_the_control_rate():
    veh = load_scenario("paper-1").vehicle
    Tc = 2.0  # slow control: every channel is capped at π/(10 Tc)
    g = design_gains(veh, 2.0, Tc)
    w = np.pi / (10 * Tc)
    assert g["heading_kp"] == pytest.approx(veh.J[2, 2] * w * w, rel=1e-12)
    assert g["heading_kd"] == pytest.approx(max(2 * w * veh.J[2, 2] - veh.linear_damping[5], 0))


def test_pure_pursuit_heading_error_decays_as_its_designed_autopilot():
    """A level target 20 deg off the bow: the heading error follows the closed-loop linear
    system of the heading PID on J ψ̈ + N_r ψ̇ = τ_r (its couplings with sway and speed stay
    below 5 % of the initial error)."""
    d = paper1_sampled("pure-pursuit", t_max=40.0,
                       target={"position_ned_m": [500.0, 500.0, 50.0]},
                       initial={"euler_deg": [0.0, 0.0, 25.0]})
    sc = load_scenario(d)
    traj = simulate(sc)
    t, err = traj["t"], traj["z2"]  # z2: the heading error ψ - ψ_d of a baseline
    assert err[0] == pytest.approx(np.deg2rad(-20.0), abs=1e-9)
    A = heading_loop_matrix(sc)
    x0 = np.array([0.0, err[0], 0.0])
    closed = np.array([(expm(A * tk) @ x0)[1] for tk in t])
    assert np.max(np.abs(err - closed)) < 0.05 * abs(err[0])
    assert abs(err[-1]) < 0.05 * abs(err[0])


def crossing_current(law, **baseline):
    """A 1500 m level line due east, a 0.6 m/s current from the side (north)."""
    d = paper1_sampled(law, t_max=1200.0, target={"position_ned_m": [0.0, 1500.0, 50.0]},
                       initial={"euler_deg": [0.0, 0.0, 90.0]},
                       current={"velocity_ned_mps": [0.6, 0.0, 0.0]})
    if baseline:
        d["baseline"] = baseline
    sc = load_scenario(d)
    traj = simulate(sc)
    t = traj["t"]
    course = np.arctan2(np.gradient(traj["y"], t), np.gradient(traj["x"], t))
    crab = (course - traj["yaw"] + np.pi) % (2 * np.pi) - np.pi  # β_c = χ - ψ
    return sc, traj, crab


def test_ilos_drives_the_cross_track_error_to_zero_in_a_constant_current():
    sc, traj, crab = crossing_current("ilos")
    assert traj.summary()["reached"]
    t, y_e = traj["t"], traj["z3_y"]
    assert np.max(np.abs(y_e[(t > 60) & (t < 120)])) > 1.0  # the current pushes it off first
    assert np.max(np.abs(y_e[t > 500])) < 2e-3
    assert np.max(np.abs(y_e[t > 700])) < 1e-4  # and still shrinking
    assert np.max(np.abs(traj["z3_z"])) < 1e-6  # level line, level flight


def test_plain_los_keeps_the_closed_form_offset_that_ilos_removes():
    """κ = 0 is plain LOS: on the line's course, atan(y_e/Δ) = β_c, so y_e = Δ tan β_c."""
    sc, traj, crab = crossing_current("ilos", ilos_kappa_mps=0.0)
    late = traj["t"] > 600
    expected = sc.baseline.lookahead * np.tan(crab[late])
    assert np.allclose(traj["z3_y"][late], expected, rtol=1e-3)
    assert np.min(np.abs(traj["z3_y"][late])) > 5.0


def test_alos_crab_angle_estimate_converges_to_the_true_one():
    sc, traj, crab = crossing_current("alos")
    assert traj.summary()["reached"]
    t, beta_hat = traj["t"], traj["z4_x"]  # z4_x: β̂ of ALOS
    late = t > 500
    assert np.degrees(np.max(np.abs(beta_hat[late] - crab[late]))) < 0.01
    assert abs(np.degrees(crab[late]).mean()) > 15.0  # a real crab angle, not zero
    assert abs(beta_hat[t < 30]).max() < 0.5 * abs(crab[late]).mean()  # it started from 0


def test_baselines_refuse_the_continuous_mode():
    d = tomllib.loads(preset_text("paper-1"))  # continuous
    d["controller"]["law"] = "ilos"
    with pytest.raises(ScenarioError, match=r"^controller\.law: 'ilos' runs in sampled mode"):
        load_scenario(d)


@pytest.mark.parametrize("section, key, value, match", [
    ("controller", "law", "los", r"^controller\.law: must be one of"),
    ("baseline", "heading_kp", 0.0, r"^baseline\.heading_kp: must be > 0"),
    ("baseline", "surge_ki", -1.0, r"^baseline\.surge_ki: must be >= 0"),
    ("baseline", "lookahead_m", "far", r"^baseline\.lookahead_m: must be a number"),
    ("baseline", "max_pitch_deg", 95.0, r"^baseline\.max_pitch_deg: must be > 0 and <= 89"),
    ("baseline", "delta", 3.0, r"^baseline\.delta: unknown key"),
])
def test_bad_baseline_input_is_refused_naming_the_field(section, key, value, match):
    d = paper1_sampled("alos", **{section: {key: value}})
    with pytest.raises(ScenarioError, match=match):
        load_scenario(d)


def test_baseline_overrides_reach_the_kernel():
    sc = load_scenario(paper1_sampled("ilos", baseline={"lookahead_m": 50.0,
                                                        "ilos_kappa_mps": 0.2}))
    assert sc.baseline.lookahead == 50.0 and sc.baseline.kappa == 0.2
    rule = design_gains(sc.law_vehicle, 2.0, 0.1)
    assert sc.baseline.heading_kp == rule["heading_kp"]  # the rest from the rule
