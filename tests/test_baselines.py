"""Baseline laws (baselines.py): they arrive in paper-1's conditions, and each shows its
textbook property against a closed form; the gain rule places the poles it says; bad input
is refused naming the field."""

import tomllib

import numpy as np
import pytest
from scipy.linalg import expm

from usbl_homing.control.baselines import LAWS, design_gains
from usbl_homing.engine.runner import simulate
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


def pair_matrices(veh, Vd, plane):
    """The coupled pair of eq. (2) linearised at level flight at V_d, derived by hand for a
    diagonal M and J (independent of the package's Jacobian): heading x = [v, r, ψ, ∫ψ] with
    m_v v̇ = -d_v v - m_u V_d r and J_z ṙ = -(m_v - m_u) V_d v - d_r r + τ_r (the Munk
    moment); pitch x = [w, q, θ, ∫θ] with m_w ẇ = -d_w w + m_u V_d q and
    J_y q̇ = -(m_u - m_w) V_d w - d_q q - B z_BG θ + τ_q (B z_BG = -B r_B,z: the righting)."""
    m, J, d = np.diag(veh.M), np.diag(veh.J), veh.linear_damping
    A, b = np.zeros((4, 4)), np.zeros(4)
    if plane == "heading":
        A[0, :2] = [-d[1] / m[1], -m[0] * Vd / m[1]]
        A[1, :2] = [-(m[1] - m[0]) * Vd / J[2], -d[5] / J[2]]
        b[1] = 1 / J[2]
    else:
        k = -veh.buoyancy_N * veh.r_B[2]
        A[0, :2] = [-d[2] / m[2], m[0] * Vd / m[2]]
        A[1, :3] = [-(m[0] - m[2]) * Vd / J[1], -d[4] / J[1], -k / J[1]]
        b[1] = 1 / J[1]
    A[2, 1] = A[3, 2] = 1.0
    return A, b


@pytest.mark.parametrize("vehicle", ["npsauv2", "remus100"])
def test_coupled_autopilots_place_the_designed_eigenvalues(vehicle):
    """The designed closed loops, on the hand-derived pairs, have the design's targets as
    eigenvalues: the pair's own modes with the unstable one reflected (NPS AUV II's sway-yaw
    pair is open-loop unstable, +0.218 1/s) and the angle at ω_n times the 2nd-order Bessel
    pair; and the loop held over the control period is stable."""
    from usbl_homing.control.autopilot import BESSEL2, MIN_BANDWIDTH

    sc = load_scenario(paper1_sampled("ilos", vehicle={"preset": vehicle}))
    veh, g = sc.law_vehicle, sc.baseline
    assert np.allclose(veh.M, np.diag(np.diag(veh.M))) and np.allclose(veh.J, np.diag(np.diag(veh.J)))
    design = design_gains(veh, 2.0, 0.1)["_design"]
    for plane, k in (("heading", [g.heading_kv, g.heading_kd, g.heading_kp, g.heading_ki]),
                     ("pitch", [g.pitch_kw, g.pitch_kd, g.pitch_kp, g.pitch_ki])):
        A, b = pair_matrices(veh, 2.0, plane)
        open_modes = np.linalg.eigvals(A[:2, :2])
        if vehicle == "npsauv2" and plane == "heading":
            assert open_modes.real.max() == pytest.approx(0.218, abs=5e-4)  # unstable alone
        w = design[plane]["bandwidth"]
        expected = np.r_[[complex(-max(abs(z.real), MIN_BANDWIDTH), z.imag) for z in open_modes],
                         w * BESSEL2]
        got = np.linalg.eigvals(A - np.outer(b, k))
        np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(expected),
                                   rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(np.sort_complex(design[plane]["closed_loop"]),
                                   np.sort_complex(expected), rtol=1e-5, atol=1e-7)
        assert design[plane]["sampled_radius"] < 1.0 and all(x != 0.0 for x in k)


def test_a_strong_righting_moment_gets_stable_non_zero_pitch_gains():
    """A small, bottom-heavy vehicle (38.6 kg, centre of buoyancy 5 cm above the centre of
    gravity): the per-channel PID rule (K_p = J ω² - B z_BG, floored at 0) gave pitch_kp = 0
    and the baselines never changed depth. The coupled design gives non-zero gains, a stable
    loop, and an ILOS run that dives toward the transponder."""
    veh_keys = dict(rigid_body_mass_kg=[38.6, 38.6, 38.6], added_mass_kg=[1.5, 35.0, 35.0],
                    rigid_body_inertia_kgm2=[0.1, 5.0, 5.0], added_inertia_kgm2=[0.0, 3.5, 3.5],
                    linear_damping=[4.0, 60.0, 60.0, 1.0, 12.0, 12.0],
                    quadratic_damping=[6.0, 300.0, 300.0, 0.1, 20.0, 20.0],
                    weight_N=378.7, buoyancy_N=378.7, center_of_buoyancy_m=[0.0, 0.0, -0.05],
                    max_force_N=60.0, max_torque_Nm=[20.0, 60.0, 60.0])
    d = paper1_sampled("ilos", t_max=120.0, vehicle=veh_keys,
                       controller={"k1": 0.1, "desired_speed_mps": 1.5},
                       simulation={"stop_radius_m": 5.0, "allow_inside_r_min": True})
    sc = load_scenario(d)
    veh = sc.law_vehicle
    wq = veh.linear_damping[4] / veh.J[1, 1]
    old_rule_kp = veh.J[1, 1] * wq * wq - (-veh.buoyancy_N * veh.r_B[2])
    assert old_rule_kp < 0  # the case of the report: the old rule floored it at 0
    g = sc.baseline
    assert all(abs(x) > 0 for x in (g.pitch_kw, g.pitch_kp, g.pitch_ki, g.pitch_kd))
    A, b = pair_matrices(veh, 1.5, "pitch")
    assert np.linalg.eigvals(A - np.outer(b, [g.pitch_kw, g.pitch_kd, g.pitch_kp,
                                               g.pitch_ki])).real.max() < 0
    traj = simulate(sc)
    assert traj["z"][-1] - traj["z"][0] > 20.0  # it dives (the target is 450 m deeper)


def test_reference_filter_step_response_is_the_closed_form():
    """ä + 2ωȧ + ω² a = ω² c from rest at 0 with c = 0.5 rad held: sampled exactly,
    a(nT) = c (1 - (1 + ω nT) e^(-ω nT)); and through ±π the filter takes the short way."""
    from usbl_homing.control.baselines import S_PSI_F, S_SET, reference_filter

    w, T, c = 0.3, 0.1, 0.5
    state = np.zeros(14)
    got = []
    for _ in range(300):
        got.append(reference_filter(state, S_PSI_F, c, 0.0, T, w, False)[0])
        state[S_SET] = 2.0
    t = T * np.arange(300)
    np.testing.assert_allclose(got, c * (1 - (1 + w * t) * np.exp(-w * t)), rtol=0, atol=1e-14)
    state = np.zeros(14)
    a = []
    for _ in range(300):  # from 170 deg to -170 deg: 20 deg through ±180, not 340 back
        a.append(reference_filter(state, S_PSI_F, np.deg2rad(-170), np.deg2rad(170), T, w,
                                  True)[0])
        state[S_SET] = 2.0
    step = np.deg2rad(20.0) * (1 - (1 + w * t) * np.exp(-w * t))
    np.testing.assert_allclose(np.unwrap(a), np.deg2rad(170) + step, atol=1e-12)


def test_terminal_phase_is_pursuit_latched_inside_the_acceptance_radius():
    """Started 60 m from the transponder with an acceptance radius of 100 m, ILOS and ALOS
    fly pure pursuit from the first instant: the same commands and path, bit for bit (one
    machine); with the switch off (0 m) ILOS flies its line and the paths differ."""
    base = dict(t_max=60.0, target={"position_ned_m": [40.0, 40.0, 60.0]})
    runs = {}
    for law, radius in (("pure-pursuit", 100.0), ("ilos", 100.0), ("alos", 100.0),
                        ("ilos", 0.0)):
        runs[law, radius] = simulate(load_scenario(paper1_sampled(
            law, baseline={"acceptance_radius_m": radius}, **base)))
    ref = runs["pure-pursuit", 100.0]
    for key in (("ilos", 100.0), ("alos", 100.0)):
        tr = runs[key]
        for col in ("x", "y", "z", "tau_q", "tau_r"):
            np.testing.assert_array_equal(tr[col], ref[col])
    assert np.abs(runs["ilos", 0.0]["y"] - ref["y"]).max() > 0.01


def test_pure_pursuit_heading_error_decays_as_its_designed_autopilot():
    """A level target 20 deg off the bow, cruising at V_d, the reference filter off (the raw
    step): the heading error follows the designed closed loop of the coupled sway-yaw pair,
    e^{(A - b k) t} x0 (the couplings with speed, roll and pitch stay below 5 % of it)."""
    d = paper1_sampled("pure-pursuit", t_max=40.0,
                       target={"position_ned_m": [500.0, 500.0, 50.0]},
                       initial={"euler_deg": [0.0, 0.0, 25.0],
                                "velocity_body_mps": [2.0, 0.0, 0.0]},
                       baseline={"reference_bandwidth": 0.0})
    sc = load_scenario(d)
    g = sc.baseline
    traj = simulate(sc)
    t, err = traj["t"], traj["z2"]  # z2: the heading error ψ - ψ_d of a baseline
    assert err[0] == pytest.approx(np.deg2rad(-20.0), abs=1e-9)
    A, b = pair_matrices(sc.law_vehicle, 2.0, "heading")
    Acl = A - np.outer(b, [g.heading_kv, g.heading_kd, g.heading_kp, g.heading_ki])
    x0 = np.array([0.0, 0.0, err[0], 0.0])
    closed = np.array([(expm(Acl * tk) @ x0)[2] for tk in t])
    assert np.max(np.abs(err - closed)) < 0.05 * abs(err[0])
    assert abs(err[-1]) < 0.05 * abs(err[0])


def crossing_current(law, **baseline):
    """A 1500 m level line due east, a 0.6 m/s current from the side (north)."""
    d = paper1_sampled(law, t_max=1200.0, target={"position_ned_m": [0.0, 1500.0, 50.0]},
                       initial={"euler_deg": [0.0, 0.0, 90.0]},
                       current={"velocity_ned_mps": [0.6, 0.0, 0.0]})
    if baseline:
        d["baseline"] = baseline
    d["baseline"] = {"acceptance_radius_m": 0.0, **d.get("baseline", {})}  # the line only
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
    assert np.max(np.abs(y_e[t > 550])) < 2e-3
    assert np.max(np.abs(y_e[t > 700])) < 1e-4  # and still shrinking
    assert np.max(np.abs(traj["z3_z"])) < 1e-6  # level line, level flight


def test_plain_los_keeps_the_closed_form_offset_that_ilos_removes():
    """κ = 0 is plain LOS: on the line's course, atan(y_e/Δ) = β_c, so y_e = Δ tan β_c."""
    sc, traj, crab = crossing_current("ilos", ilos_kappa_mps=0.0)
    # steady tracking: late, and two look-aheads or more from the transponder (closer, the
    # line's geometry changes within a look-ahead and the offset is no longer steady)
    late = (traj["t"] > 600) & (traj["true_range"] > 2 * sc.baseline.lookahead)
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
    ("baseline", "heading_kp", 2e9, r"^baseline\.heading_kp: must be >= -1e\+09"),
    ("baseline", "reference_bandwidth", -1.0, r"^baseline\.reference_bandwidth: must be >= 0"),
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
