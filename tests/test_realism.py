"""Paper simulation 3 and the USBL effects real vehicles meet (sampled mode)."""

import dataclasses
import json

import numpy as np
import pytest

from usbl_homing.cli import main
from usbl_homing.control.homing import homing_law
from usbl_homing.rotations import euler_zyx_from_rotmat, quat_to_rotmat, rotmat_from_euler_zyx
from usbl_homing.engine.runner import initial_state, loop_config, simulate
from usbl_homing.scenario import load_scenario, preset_text
from usbl_homing.sensing.sensors import direction_covariance, gate_accepts, onboard_measurements
from usbl_homing.sensing.sensors import usbl_fix as _usbl_fix


def usbl_fix(X, rho_ping, cfg, rng):
    return _usbl_fix(X, rho_ping, cfg.target, cfg.sensors, cfg.usbl, cfg.usbl_true, rng)


def gate(e, e_pred, cfg):
    return gate_accepts(e, e_pred, cfg.sensors, cfg.usbl.sound_speed)
from usbl_homing.model.usbl import ReceiverArray, hemisphere17, sharp17
from usbl_homing.model.vehicle import linear_acceleration


@pytest.fixture(scope="module")
def paper3():
    return load_scenario("paper-3")


def with_realism(sc, **kw):
    return dataclasses.replace(sc, realism=dataclasses.replace(sc.realism, **kw))


def std_interval(samples, sigma, z=5.0):
    """The sample standard deviation is within z standard errors (σ/√(2n)) of σ."""
    n = samples.size
    return abs(samples.std() - sigma) <= z * sigma / np.sqrt(2 * n)


def test_onboard_noise_statistics(paper3):
    cfg = loop_config(paper3)
    X = initial_state(paper3, cfg)
    X[7:10] = [1.9, 0.05, -0.02]
    X[10:13] = [0.01, -0.02, 0.03]
    rng = np.random.default_rng(7)
    n = 4000
    dv, dw, de = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    eul = euler_zyx_from_rotmat(quat_to_rotmat(X[3:7]))
    for k in range(n):
        v_r, omega, R_m, _ = onboard_measurements(X, np.zeros(4), cfg.sensors, cfg.veh_plant, rng)
        dv[k], dw[k] = v_r - X[7:10], omega - X[10:13]
        de[k] = euler_zyx_from_rotmat(R_m) - eul
    r = paper3.realism
    assert r.dvl_sigma == 0.01 and r.gyro_sigma == pytest.approx(np.deg2rad(0.1))
    for i in range(3):
        assert std_interval(dv[:, i], 0.01)
        assert std_interval(dw[:, i], np.deg2rad(0.1))
        assert abs(dv[:, i].mean()) < 5 * 0.01 / np.sqrt(n)
    assert std_interval(de[:, 0], np.deg2rad(0.03))
    assert std_interval(de[:, 1], np.deg2rad(0.03))
    assert std_interval(de[:, 2], np.deg2rad(0.3))


def test_usbl_noise_statistics(paper3):
    """Range error std = V_S σ_range; the direction error's covariance is the predicted
    P C_d P (differential mode through eq. 4)."""
    cfg = loop_config(paper3)
    X = initial_state(paper3, cfg)
    rng = np.random.default_rng(8)
    e_true = quat_to_rotmat(X[3:7]).T @ (paper3.target_ned - X[0:3])
    rho = np.linalg.norm(e_true)
    d = e_true / rho
    n = 4000
    fixes = np.array([usbl_fix(X, -1.0, cfg, rng)[0] for _ in range(n)])
    rng_err = np.linalg.norm(fixes, axis=1) - rho
    assert std_interval(rng_err, 1500.0 * 1e-3)
    dirs = fixes / np.linalg.norm(fixes, axis=1)[:, None]
    P = np.eye(3) - np.outer(d, d)
    C = direction_covariance(paper3.array, 1e-6)
    pred = P @ C @ P
    emp = np.cov((dirs - d).T)
    # compare along the two principal lateral axes
    w, V = np.linalg.eigh(pred)
    for k in (1, 2):
        v = V[:, k]
        s_pred = np.sqrt(w[k])
        assert std_interval((dirs - d) @ v, s_pred), (np.sqrt(v @ emp @ v), s_pred)


def test_same_seed_same_bytes_different_seed_different_run(tmp_path):
    text = preset_text("paper-3").replace("t_max_s = 1500.0", "t_max_s = 60.0")
    path = tmp_path / "p3short.toml"
    path.write_text(text)
    for name, seed in (("a", 11), ("b", 11), ("c", 12)):
        assert main(["run", str(path), "--out", str(tmp_path / name), "--seed", str(seed),
                     "--no-plots"]) == 1  # t_max: not reached in 60 s
    a, b, c = ((tmp_path / n / "run.csv").read_bytes() for n in "abc")
    assert a == b
    assert a != c
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["seed"] == 11


def homed(traj):
    """The vehicle got home as far as it can know (it believed itself inside the stop radius
    before t_max), and truly ended within 5 m of it (the range noise is 1.5 m): arrived or
    stopped short by a bounded miss."""
    s = traj.summary()
    return s["status"] in ("arrived", "stopped-short") and (
        s["final_true_range_m"] < s["stop_radius_m"] + 5.0)


@pytest.mark.parametrize("seed", range(20))
def test_paper3_homes_for_each_seed(paper3, seed):
    traj = simulate(paper3, seed=seed)
    assert homed(traj), traj.summary()


def test_paper3_draws_parameters_within_20_percent(paper3):
    v0 = paper3.vehicle
    sc = dataclasses.replace(paper3, t_max=1.0)
    vs = [simulate(sc, seed=s).plant_vehicle for s in range(30)]
    ratios = np.array([np.concatenate([np.diag(v.M) / np.diag(v0.M), np.diag(v.J) / np.diag(v0.J),
                                       v.linear_damping / v0.linear_damping])
                       for v in vs])
    assert np.all((ratios >= 0.8) & (ratios <= 1.2))
    assert ratios.std() > 0.08  # spread like U(0.8, 1.2) (std 0.115), not a constant
    assert not np.array_equal(vs[0].M, vs[1].M)
    # the law keeps the nominal vehicle
    assert np.array_equal(sc.law_vehicle.M, v0.M)


def test_fixed_perturbation_is_used(tmp_path):
    text = preset_text("paper-3").replace(
        "fraction = 0.2                 # plant M, J and damping each times U(0.8, 1.2), drawn per seed",
        "mass_factors = [1.1, 0.9, 1.0]\ninertia_factors = [1.0, 1.0, 1.2]\n"
        "linear_damping_factors = [1, 1, 1, 1, 1, 1]\nquadratic_damping_factors = [1, 1, 1, 1, 1, 0.8]")
    import tomllib
    sc = dataclasses.replace(load_scenario(tomllib.loads(text)), t_max=1.0)
    v = simulate(sc, seed=3).plant_vehicle
    np.testing.assert_allclose(np.diag(v.M) / np.diag(sc.vehicle.M), [1.1, 0.9, 1.0])
    np.testing.assert_allclose(np.diag(v.J) / np.diag(sc.vehicle.J), [1.0, 1.0, 1.2])
    np.testing.assert_allclose(v.quadratic_damping[5] / sc.vehicle.quadratic_damping[5], 0.8)


def test_saturation_holds_and_is_measured(paper3):
    traj = simulate(dataclasses.replace(paper3, log_every=1, t_max=120.0), seed=0)
    s = traj.summary()
    lim = np.concatenate([[paper3.vehicle.max_force_N], paper3.vehicle.max_torque_Nm])
    tau = traj.columns("tau_u", "tau_p", "tau_q", "tau_r")
    assert np.all(np.abs(tau) <= lim * (1 + 1e-12))
    # τ_q saturates in the first seconds, as in the paper
    assert s["saturation_time_s"]["tau_q"] > 0.5
    assert np.any(np.abs(tau[:200, 2]) == lim[2])
    # the metrics agree with the log (log_every = 1: one row per plant step)
    dt = paper3.dt
    at_limit = np.abs(tau) >= lim * (1 - 1e-12)
    np.testing.assert_allclose(at_limit[:-1].sum(0) * dt,
                               [s["saturation_time_s"][c] for c in ("tau_u", "tau_p", "tau_q", "tau_r")],
                               atol=0.11)
    np.testing.assert_allclose([s["control_effort"][c] for c in ("tau_u", "tau_p", "tau_q", "tau_r")],
                               (tau[:-1] ** 2).sum(0) * dt, rtol=1e-9)
    np.testing.assert_allclose([s["peak_input"][c] for c in ("tau_u", "tau_p", "tau_q", "tau_r")],
                               np.abs(tau[:-1]).max(0), rtol=1e-12)
    p = traj.columns("x", "y", "z")
    assert s["path_length_m"] == pytest.approx(np.linalg.norm(np.diff(p, axis=0), axis=1).sum(),
                                               rel=1e-9)


def test_one_hertz_pings_with_30_percent_dropouts_reach(paper3):
    for latency in (False, True):
        sc = with_realism(paper3, ping_period=1.0, dropout_probability=0.3, latency=latency)
        traj = simulate(sc, seed=4)
        u = traj.summary()["usbl_fixes"]
        assert homed(traj)
        assert abs(u["dropped"] / u["pings"] - 0.3) < 0.06
        assert u["used"] == u["received"] == u["pings"] - u["dropped"]
        assert u["pings"] <= traj["t"][-1] / 1.0 + 1


def test_dropout_grows_with_range(paper3):
    sc = with_realism(paper3, dropout_per_km=1.0)  # p = ρ / 1 km
    traj = simulate(dataclasses.replace(sc, t_max=100.0), seed=0)  # ρ ≈ 840..700 m
    u = traj.summary()["usbl_fixes"]
    assert 0.65 < u["dropped"] / u["pings"] < 0.9


def test_gate_rejects_10_m_outliers_and_keeps_good_fixes(paper3):
    """Outliers of 10 m in 10 % of the fixes. With a quarter of the paper's USBL noise, 10 m is
    beyond 4 σ of the innovation everywhere on the path, and the gate rejects them all."""
    sc = with_realism(paper3, outlier_probability=0.1, outlier_magnitude=10.0,
                      gate="innovation", toa_sigma=0.25e-6, range_time_sigma=0.25e-3)
    traj = simulate(sc, seed=1)
    u = traj.summary()["usbl_fixes"]
    good = u["received"] - u["outliers_injected"]
    assert homed(traj)
    assert u["outliers_injected"] > 300
    assert u["outliers_rejected"] >= 0.99 * u["outliers_injected"]
    assert u["good_rejected"] <= 0.05 * good
    # without the gate the same outliers are all used
    traj = simulate(with_realism(sc, gate="none"), seed=1)
    assert traj.summary()["usbl_fixes"]["rejected"] == 0


def test_gate_statistic_is_chi_square(paper3):
    """For good fixes against the true position, νᵀ(S/2)⁻¹ν follows χ²(3): the gate's S is
    the fix's own covariance doubled (for the prediction's error), so the gate at g sigmas
    accepts a fix with probability P(χ²₃ <= 2 g²)."""
    sc = with_realism(paper3, gate="innovation", gate_floor=1e-9)
    cfg = loop_config(sc)
    X = initial_state(sc, cfg)
    rng = np.random.default_rng(3)
    e_true = quat_to_rotmat(X[3:7]).T @ (sc.target_ned - X[0:3])
    acc = np.mean([gate(usbl_fix(X, -1.0, cfg, rng)[0], e_true, cfg) for _ in range(3000)])
    assert acc > 0.999  # g = 4: P(χ²₃ <= 32) ≈ 1 - 5e-7
    cfg_tight = cfg._replace(sensors=cfg.sensors._replace(gate_sigmas=np.sqrt(3.0 / 2.0)))
    acc_mean = np.mean([gate(usbl_fix(X, -1.0, cfg, rng)[0], e_true, cfg_tight)
                        for _ in range(3000)])
    assert abs(acc_mean - 0.608) < 0.04  # g² = 3/2: P(χ²₃ <= 3) = 0.608


def test_gate_decides_as_numpy_computes_the_statistic(paper3):
    """The gate's νᵀ S⁻¹ ν <= g² against the same S built with numpy and solved by
    np.linalg.solve (S = 2 (ρ² P C_d P + (V_S σ_r)² d dᵀ) + floor² I), on random
    predictions and fixes, cases at the threshold (within 1e-9) left out."""
    cfg = loop_config(with_realism(paper3, gate="innovation"))
    s, vs = cfg.sensors, cfg.usbl.sound_speed
    rng = np.random.default_rng(21)
    decided = accepted = 0
    for _ in range(2000):
        e_pred = rng.normal(size=3) * rng.uniform(1.0, 800.0)
        e_fix = e_pred + rng.normal(size=3) * rng.uniform(0.01, 30.0)
        rho = np.linalg.norm(e_pred)
        d = e_pred / rho
        P = np.eye(3) - np.outer(d, d)
        S = 2.0 * (rho ** 2 * P @ s.dir_cov @ P + (vs * s.range_time_sigma) ** 2 * np.outer(d, d))
        S += s.gate_floor_m ** 2 * np.eye(3)
        nu = e_fix - e_pred
        q = nu @ np.linalg.solve(S, nu)
        g2 = s.gate_sigmas ** 2
        if abs(q - g2) > 1e-9 * g2:
            assert gate(e_fix, e_pred, cfg) == (q <= g2)
            assert gate(tuple(e_fix), tuple(e_pred), cfg) == (q <= g2)  # tuples, as the loop
            decided += 1
            accepted += q <= g2
    assert decided > 1900 and 100 < accepted < decided - 100  # both outcomes, often


def test_sound_speed_error_and_misalignment(paper3):
    """A 1 % sound-speed error scales the range by c_assumed / c_true; a mounting
    misalignment R_m turns the measured direction by R_mᵀ (noise-free)."""
    base = with_realism(paper3, toa_sigma=0.0, range_time_sigma=0.0)
    cfg = loop_config(base)
    X = initial_state(base, cfg)
    e_true = quat_to_rotmat(X[3:7]).T @ (base.target_ned - X[0:3])
    sc = with_realism(base, sound_speed_error=15.0)
    e = usbl_fix(X, -1.0, loop_config(sc), np.random.default_rng(0))[0]
    np.testing.assert_allclose(np.linalg.norm(e), np.linalg.norm(e_true) * 1500.0 / 1515.0,
                               rtol=1e-12)
    np.testing.assert_allclose(e / np.linalg.norm(e), e_true / np.linalg.norm(e_true), atol=1e-12)
    mis = np.deg2rad([1.0, -2.0, 3.0])
    sc = with_realism(base, misalignment=mis)
    e = usbl_fix(X, -1.0, loop_config(sc), np.random.default_rng(0))[0]
    Rm = rotmat_from_euler_zyx(mis)
    np.testing.assert_allclose(e, Rm.T @ e_true, rtol=1e-10)
    # and the loop still gets there with both
    assert homed(simulate(with_realism(paper3, sound_speed_error=15.0, misalignment=mis), seed=0))


def test_sharp_array_privileges_the_x_axis():
    """Section VI's remark, measured: against hemisphere17 of the same radius, sharp17 has less
    direction noise for a target ahead and more for one abeam."""
    def lateral_sigma(receivers, d):
        C = direction_covariance(ReceiverArray(receivers), 1e-6)
        P = np.eye(3) - np.outer(d, d)
        return np.sqrt(np.trace(P @ C @ P) / 2)

    ahead, abeam = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    h, s = hemisphere17(0.2), sharp17(0.2)
    assert lateral_sigma(s, ahead) < 0.9 * lateral_sigma(h, ahead)
    assert lateral_sigma(s, abeam) > 1.2 * lateral_sigma(h, abeam)
    # Monte Carlo through the simulator's fix agrees with the covariance for the target ahead
    sc = load_scenario("paper-3")
    arr = ReceiverArray(s)
    sc = dataclasses.replace(sc, array=arr)
    cfg = loop_config(sc)
    X = np.zeros(22)
    X[3] = 1.0
    X[0:3] = sc.target_ned - [500.0, 0, 0]  # target straight ahead, 500 m
    rng = np.random.default_rng(2)
    dirs = np.array([usbl_fix(X, -1.0, cfg, rng)[0] for _ in range(3000)])
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    assert std_interval(dirs[:, 1], lateral_sigma(s, ahead))


def test_accelerometer_option_is_remark_3(paper3):
    """With the measured acceleration equal to the model's, the law is unchanged; the loop with
    the accelerometer (and its noise) reaches."""
    cfg = loop_config(paper3)
    X = initial_state(paper3, cfg)
    X[7:10] = [1.5, 0.1, -0.05]
    X[10:13] = [0.02, -0.01, 0.03]
    R = quat_to_rotmat(X[3:7])
    e = R.T @ (paper3.target_ned - X[0:3])
    args = (e / np.linalg.norm(e), np.linalg.norm(e), X[7:10], np.array([0.1, -0.3, 0.0]),
            np.zeros(3), np.zeros(3), X[10:13], R, X[13:16], np.array([1.0, 0, 0, 0]), cfg.gains, cfg.veh_law)
    model = homing_law(*args, np.zeros(3), False, True)
    accel = linear_acceleration(R, X[7:10], X[10:13], model[0][0], cfg.veh_law)
    measured = homing_law(*args, accel, True, True)
    np.testing.assert_allclose(measured[0], model[0], rtol=1e-12, atol=1e-9)
    wrong = homing_law(*args, accel + [0.1, 0, 0], True, True)
    assert np.max(np.abs(wrong[0] - model[0])) > 1.0
    sc = with_realism(paper3, use_accel=True, accel_sigma=0.01)
    assert homed(simulate(sc, seed=0))


BAD_OPTIONS = [
    ("[usbl]", "[usbl]\ndropout_probability = 1.5", "usbl.dropout_probability"),
    ("[usbl]", "[usbl]\noutlier_probability = -0.1", "usbl.outlier_probability"),
    ("[usbl]", "[usbl]\noutlier_magnitude_m = -3.0", "usbl.outlier_magnitude_m"),
    ("[usbl]", "[usbl]\ndropout_per_km = -1.0", "usbl.dropout_per_km"),
    ('gate = "none"', 'gate = "magic"', "usbl.gate"),
    ("[usbl]", "[usbl]\ngate_sigmas = 0.0", "usbl.gate_sigmas"),
    ('ping_period_s = "control"', "ping_period_s = 0.15", "usbl.ping_period_s"),
    ('ping_period_s = "control"', "ping_period_s = -1.0", "usbl.ping_period_s"),
    ("acoustic_latency = false", "acoustic_latency = 1", "usbl.acoustic_latency"),
    ("[usbl]", "[usbl]\nsound_speed_error_mps = 2000.0", "usbl.sound_speed_error_mps"),
    ("[usbl]", "[usbl]\nmisalignment_deg = [1.0, 2.0]", "usbl.misalignment_deg"),
    ("toa_sigma_s = 1e-6", "toa_sigma_s = -1e-6", "usbl.toa_sigma_s"),
    ("dvl_sigma_mps = 0.01", "dvl_sigma_mps = -0.01", "sensors.dvl_sigma_mps"),
    ("yaw_sigma_deg = 0.3", "yaw_sigma_deg = \"big\"", "sensors.yaw_sigma_deg"),
    ("accelerometer = false", "accelerometer = \"yes\"", "sensors.accelerometer"),
    ("[sensors]", "[sensors]\nmagnetometer = true", "sensors.magnetometer"),
    ("saturation = true", "saturation = 2", "actuators.saturation"),
    ("fraction = 0.2 ", "fraction = 1.5 ", "uncertainty.fraction"),
    ("fraction = 0.2 ", "mass_factors = [1.0, 1.0]\nfraction = 0.0 ", "uncertainty.mass_factors"),
    ('mode = "sampled" ', 'mode = "continuous" ', "simulation.mode"),
]


@pytest.mark.parametrize("old,new,field", BAD_OPTIONS, ids=[b[2] + str(i) for i, b in enumerate(BAD_OPTIONS)])
def test_new_options_refused_cleanly(tmp_path, capsys, old, new, field):
    text = preset_text("paper-3")
    assert old in text, old
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert (field in err) or (field == "simulation.mode" and "sampled" in err), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_bad_seed_refused(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["run", "paper-3", "--out", str(tmp_path), "--seed", "-3"])
    assert exc.value.code == 2
    assert "--seed" in capsys.readouterr().err
