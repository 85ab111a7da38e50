"""Verdicts judged on the truth (issue: truthful verdicts): the run ends on the vehicle's
belief, the status on its true position; exit codes; divergence; interruption; and the
load-time checks that keep a verdict meaningful (integration step, degenerate starts)."""

import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest
from scipy.optimize import brentq

from usbl_homing.checks import RK4_LIMIT, GeometryWarning, StepWarning, steady_vertical_speed
from usbl_homing.cli import main
from usbl_homing.engine.runner import EXIT_CODES, simulate
from usbl_homing.scenario import Gains, ScenarioError, load_scenario, preset_text


def source(name="paper-1", **edits):
    """A preset as a dict, with ``section.key = value`` edits."""
    import tomllib
    data = tomllib.loads(preset_text(name))
    for path, value in edits.items():
        sec, key = path.split("__")
        data.setdefault(sec, {})[key] = value
    return data


def test_paper3_stops_short_and_says_so():
    traj = simulate(load_scenario("paper-3"), seed=0)
    s = traj.summary()
    # the vehicle believed it was inside; truly it was not
    assert s["final_range_m"] < s["stop_radius_m"] < s["final_true_range_m"]
    assert s["status"] == "stopped-short" and s["reached"] is False
    assert s["miss_m"] == pytest.approx(s["final_true_range_m"] - s["stop_radius_m"], abs=0)
    assert s["time_to_reach_s"] is None and s["believed_arrival_s"] == s["t_final"]
    # the logged true range is the truth, the logged rho the belief
    assert traj["true_range"][-1] == pytest.approx(s["final_true_range_m"], rel=1e-12)
    assert traj["rho"][-1] == s["final_range_m"]
    assert traj.exit_code == 1


def test_arrival_is_judged_on_the_true_range(paper1):
    s = paper1.summary()
    assert s["status"] == "arrived" and s["reached"] is True
    assert s["final_true_range_m"] <= s["stop_radius_m"]
    assert s["miss_m"] is None and s["time_to_reach_s"] == s["t_final"]
    # noise-free: belief and truth agree to rounding
    assert abs(s["final_true_range_m"] - s["final_range_m"]) < 1e-9
    assert paper1.exit_code == 0


def test_timeout():
    sc = load_scenario(source(simulation__t_max_s=5.0))
    s = simulate(sc).summary()
    assert s["status"] == "timeout" and s["t_final"] == pytest.approx(5.0)
    assert EXIT_CODES["timeout"] == 1


def stiff(sc, k3):
    """K3 = k3 I past the load-time check (a user of the Python API can build anything)."""
    g = sc.gains
    return dataclasses.replace(sc, gains=Gains(g.k1, g.K2, k3 * np.eye(3), g.desired_speed,
                                               g.current_limit))


def rk4_amplification(x):
    """RK4's growth factor per step for ż = -λz with x = λ dt (a closed form)."""
    return 1 - x + x ** 2 / 2 - x ** 3 / 6 + x ** 4 / 24


def test_step_limit_is_rk4s_and_refused_beyond_it():
    # the limit used is where RK4's amplification reaches 1 on the negative real axis
    assert rk4_amplification(RK4_LIMIT - 0.001) < 1 < rk4_amplification(RK4_LIMIT + 0.001)
    with pytest.raises(ScenarioError, match=r"simulation.dt_s: .*K3.* beyond RK4's stability "
                                            r"limit 2.785; use dt_s <= 0.00"):
        load_scenario(source(controller__K3=[280.0, 280.0, 280.0]))
    with pytest.warns(StepWarning, match="simulation.dt_s"):
        load_scenario(source(controller__K3=[270.0, 270.0, 270.0]))


def test_a_refused_step_does_diverge_and_diverged_is_reported(tmp_path, monkeypatch, capsys):
    sc = stiff(load_scenario(source(simulation__t_max_s=30.0)), 300.0)
    traj = simulate(sc)
    s = traj.summary()
    assert s["status"] == "diverged" and s["diverged_at_s"] is not None
    assert s["diverged_at_s"] < 30.0
    # strict JSON, no NaN anywhere
    text = json.dumps(s, allow_nan=False)
    assert "NaN" not in text
    # the command line exits 3 with the status first
    import usbl_homing.cli as cli
    monkeypatch.setattr(cli, "load_scenario", lambda name: sc)
    assert main(["run", "x", "--out", str(tmp_path / "d"), "--no-plots"]) == 3
    out = capsys.readouterr().out
    assert out.startswith("paper-1: diverged")
    back = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert back["status"] == "diverged"


def test_sampled_loop_step_limit():
    data = source("paper-3", controller__k1=25.0)  # k1 T = 2.5 > 2 at 10 Hz
    with pytest.raises(ScenarioError, match="simulation.control_period_s: controller.k1"):
        load_scenario(data)


def test_degenerate_starts_refused():
    with pytest.raises(ScenarioError, match="simulation.stop_radius_m: .* not smaller than the "
                                            "start range"):
        load_scenario(source(simulation__stop_radius_m=900.0))
    with pytest.raises(ScenarioError, match="must differ"):
        load_scenario(source(initial__position_ned_m=[500.0, 500.0, 500.0]))
    # a tiny Y_v makes R_min huge: refused, naming R_min
    data = source()
    data["vehicle"]["linear_damping"] = [74.0, 1e-3, 1e-3, 10.0, 100.0, 100.0]
    with pytest.raises(ScenarioError, match="R_min = .* not smaller than the start range"):
        load_scenario(data)


def test_near_coplanar_array_warned_with_its_noise():
    flat = [[0.1, 0, 0], [-0.1, 0, 0], [0, 0.1, 0], [0, -0.1, 0], [0, 0, 1e-4]]
    data = source("paper-3")
    data["array"] = {"receivers_m": flat}
    with pytest.warns(GeometryWarning, match=r"nearly coplanar \(condition number .* direction "
                                             r"noise reaches"):
        load_scenario(data)


def test_weight_and_buoyancy_warned_with_the_sink_rate():
    data = source()
    data["vehicle"]["buoyancy_N"] = 52000.0
    with pytest.warns(GeometryWarning, match=r"differ by .* N: left alone the vehicle sinks at "
                                             r"about"):
        sc = load_scenario(data)
    v = sc.vehicle
    net = v.weight_N - v.buoyancy_N
    Zw, Zww = v.linear_damping[2], v.quadratic_damping[2]
    w_ref = brentq(lambda w: Zw * w + Zww * w * abs(w) - net, 0.0, 100.0)  # scipy root
    assert steady_vertical_speed(v) == pytest.approx(w_ref, rel=1e-10)
    data["vehicle"].pop("buoyancy_N")
    data["vehicle"]["ballast"] = "neutral"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_scenario(data).vehicle.buoyancy_N == load_scenario(data).vehicle.weight_N


def test_r_min_81_takes_magnitudes_of_the_off_diagonal_terms():
    """(81) as printed uses |m12|, |m13|: the bound of Appendix J takes magnitudes (88), so
    the sign of an off-diagonal mass term cannot lower R_min."""
    base = load_scenario("paper-1").vehicle

    def with_m12(m12, m13):
        M = base.M.copy()
        M[0, 1] = M[1, 0] = m12
        M[0, 2] = M[2, 0] = m13
        return dataclasses.replace(base, M=M)

    Yv, Zw = base.linear_damping[1], base.linear_damping[2]
    Yvv, Zww = base.quadratic_damping[1], base.quadratic_damping[2]
    for m12, m13 in ((-400.0, 250.0), (400.0, -250.0), (-400.0, -250.0)):
        a, b = abs(m12), abs(m13)
        expect = max(base.M[0, 0] * 2.0 / min(Yv, Zw),
                     max(2 * a, a + b) / Yvv, max(a + b, 2 * b) / Zww)  # written from (14), (81)
        assert with_m12(m12, m13).r_min(2.0) == pytest.approx(expect, rel=1e-12)
    assert with_m12(-400.0, -250.0).r_min(2.0) == with_m12(400.0, 250.0).r_min(2.0)


def test_interrupted_run_returns_what_was_done(tmp_path):
    sc = load_scenario(long_run_file(tmp_path))
    simulate(dataclasses.replace(sc, t_max=1.0))  # compile first
    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    traj = simulate(sc, stop=stop)
    s = traj.summary()
    assert s["status"] == "interrupted" and traj.exit_code == 130
    assert 0 < s["t_final"] < 40000.0 and len(traj["t"]) >= 2
    assert traj["t"][-1] == pytest.approx(s["steps"] * sc.dt)  # the last instant is logged


def test_slices_are_bit_identical_to_one_pass(monkeypatch):
    """The kernel runs in slices of a few thousand steps; the result cannot depend on where
    they fall (compare with one slice for the whole run)."""
    import usbl_homing.engine.runner as runner
    sc = load_scenario("paper-3")
    a = simulate(sc, seed=3)
    monkeypatch.setattr(runner, "FIRST_SLICE_STEPS", 10 ** 7)
    b = simulate(sc, seed=3)
    monkeypatch.setattr(runner, "FIRST_SLICE_STEPS", 97)
    monkeypatch.setattr(runner, "SLICE_WALL_S", 1e-9)  # every slice 97 steps
    c = simulate(sc, seed=3)
    assert np.array_equal(a.data, b.data) and np.array_equal(a.data, c.data)
    assert a.summary() | {"wall_time_s": 0} == c.summary() | {"wall_time_s": 0}


def long_run_file(tmp_path):
    # longer than the 15 s the Ctrl-C test waits, whatever the speed (4e7 plant steps)
    text = preset_text("paper-1").replace("[500.0, 500.0, 500.0]", "[600000.0, 0.0, 50.0]")
    text = text.replace("t_max_s = 1500.0", "t_max_s = 400000.0")
    text = text.replace("log_every = 10 ", "log_every = 1000 ")
    assert "400000.0" in text and "log_every = 1000 " in text
    path = tmp_path / "long.toml"
    path.write_text(text)
    return path


def test_ctrl_c_during_run_writes_the_partial_run(tmp_path):
    path = long_run_file(tmp_path)
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "usbl_homing.cli", "run", str(path), "--out",
                             str(out), "--no-plots"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(15.0)  # the kernels load (or compile) first
    assert proc.poll() is None
    sent = time.time()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert time.time() - sent < 5.0  # stops within a slice or two
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["t_final"] > 0
    assert stdout.startswith("paper-1: interrupted")


def test_verdict_line_leads_with_status_and_truth(tmp_path, capsys):
    assert main(["run", "paper-3", "--out", str(tmp_path / "p3"), "--no-plots"]) == 1
    out = capsys.readouterr().out
    assert out.startswith("paper-3: stopped-short, true final range ")
    assert out.index("true final range") < out.index("believed range")
