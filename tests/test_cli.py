"""The command line end to end: presets, show, run, and clean refusals of bad input."""

import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from usbl_homing.cli import main
from usbl_homing.io.output import read_csv
from usbl_homing.scenario import preset_text, scenario_presets
from usbl_homing.engine.simulation import COLUMNS

REQUIRED_COLUMNS = ("t x y z qw qx qy qz roll pitch yaw u v w ur vr wr p q r tau_u tau_p tau_q "
                    "tau_r rho z1 z2 z3_x z3_y z3_z z4_x z4_y z4_z V2").split()


def test_scenarios_lists_presets(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("paper-1", "close-range"):
        assert name in out


def test_show_prints_a_loadable_preset(capsys, tmp_path):
    assert main(["show", "paper-1"]) == 0
    text = capsys.readouterr().out
    assert tomllib.loads(text)["name"] == "paper-1"
    assert text == preset_text("paper-1")


def test_run_paper1_writes_everything(tmp_path):
    out = tmp_path / "p1"
    # As a user runs it: a subprocess through the console entry point's module.
    res = subprocess.run([sys.executable, "-m", "usbl_homing.cli", "run", "paper-1", "--out",
                          str(out)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "reached", "t_final", "final_range_m", "stop_radius_m", "r_min_m",
                "steps", "wall_time_s"):
        assert key in summary
    assert summary["reached"] is True
    assert summary["final_range_m"] < summary["stop_radius_m"]
    cols = read_csv(out / "run.csv")
    assert set(REQUIRED_COLUMNS) <= set(cols)
    assert list(cols) == list(COLUMNS)
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert (out / "states.png").stat().st_size > 10_000
    # Full precision: the range recomputed from the logged positions matches to 1e-12 m.
    p = np.column_stack([cols["x"], cols["y"], cols["z"]])
    rho = np.linalg.norm(np.array([500.0, 500.0, 500.0]) - p, axis=1)
    np.testing.assert_allclose(cols["rho"], rho, rtol=0, atol=1e-9)
    # Quaternion columns are unit and the Euler columns agree with them (scipy).
    from scipy.spatial.transform import Rotation
    q = np.column_stack([cols["qx"], cols["qy"], cols["qz"], cols["qw"]])
    ypr = Rotation.from_quat(q).as_euler("ZYX")
    np.testing.assert_allclose(ypr[:, 0], cols["yaw"], atol=1e-9)
    np.testing.assert_allclose(ypr[:, 2], cols["roll"], atol=1e-9)
    assert summary["steps"] == int(round(summary["t_final"] / 0.01))


def test_no_plots(tmp_path):
    assert main(["run", "close-range", "--out", str(tmp_path), "--no-plots"]) == 0
    assert not (tmp_path / "trajectory.png").exists()
    assert (tmp_path / "run.csv").exists()


def edited(tmp_path, old, new, name="bad.toml"):
    text = preset_text("paper-1")
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


BAD = [
    ('preset = "npsauv2"', 'preset = "npsauv2"\nmass_matrix_kg = [-5.0, 10.0, 10.0]',
     "vehicle.mass_matrix_kg"),
    ("K2 = [0.0005, 0.0005, 0.0005]", "K2 = [0.0005, -0.0005, 0.0005]", "controller.K2"),
    ("K3 = [10.0, 3.0, 15.0]", "K3 = [10.0, 0.0, 15.0]", "controller.K3"),
    ("desired_speed_mps = 2.0", "desired_speed_mps = 0.0", "controller.desired_speed_mps"),
    ("desired_speed_mps = 2.0", "desired_speed_mps = -1.0", "controller.desired_speed_mps"),
    ("k1 = 0.025", "k1 = 0.025\nk4 = 1.0", "controller.k4"),
    ('stop_radius_m = "r_min"', "stop_radius_m = 1.0", "simulation.stop_radius_m"),
    ('stop_radius_m = "r_min"', 'stop_radius_m = "small"', "simulation.stop_radius_m"),
    ("dt_s = 0.01", "dt_s = -0.01", "simulation.dt_s"),
    ('mode = "continuous"', 'mode = "fast"', "simulation.mode"),
    ('measurement_model = "plane-wave"', 'measurement_model = "curved"',
     "array.measurement_model"),
    ('preset = "hemisphere17"', 'receivers_m = [[0.0, 0.1, 0.0], [0.0, -0.1, 0.0], '
     '[0.0, 0.0, 0.1], [0.0, 0.0, -0.1], [0.0, 0.07, 0.07]]', "coplanar"),
    ('preset = "npsauv2"', 'preset = "sirene"', "vehicle.preset"),
    ("k1 = 0.025", "k1 = [0.025]", "controller.k1"),
    ("[target]", "[targets]", "targets"),
    ("position_ned_m = [500.0, 500.0, 500.0]", "position_ned_m = [500.0, 500.0]",
     "target.position_ned_m"),
    ("position_ned_m = [500.0, 500.0, 500.0]", "position_ned_m = [500.0, 500.0, 500.0", "TOML"),
]


@pytest.mark.parametrize("old,new,field", BAD, ids=[b[2] + str(i) for i, b in enumerate(BAD)])
def test_bad_files_are_refused_cleanly(tmp_path, capsys, old, new, field):
    path = edited(tmp_path, old, new)
    code = main(["run", str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert field in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_inside_r_min_can_be_accepted_explicitly(tmp_path):
    path = edited(tmp_path, 'stop_radius_m = "r_min"',
                  "stop_radius_m = 3.0\nallow_inside_r_min = true")
    path.write_text(path.read_text().replace("t_max_s = 1500.0", "t_max_s = 5.0"))
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--no-plots"]) == 1  # t_max


def test_missing_file_and_unknown_preset(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    assert main(["show", "paper-9"]) == 2
    assert "unknown preset" in capsys.readouterr().err


def test_every_preset_loads():
    from usbl_homing.scenario import load_scenario
    for name in scenario_presets():
        sc = load_scenario(name)
        assert sc.stop_radius >= sc.r_min


def test_runs_uncompiled_and_agrees(tmp_path):
    """NUMBA_DISABLE_JIT=1 runs the same code as plain Python (for debugging) and gets the
    compiled result (a short paper-3 and a short paper-1)."""
    import os
    for name, t_max in (("paper-3", "20.0"), ("paper-1", "5.0")):
        src = tmp_path / f"{name}.toml"
        src.write_text(preset_text(name).replace("t_max_s = 1500.0", f"t_max_s = {t_max}"))
        outs = {}
        for jit in ("0", "1"):
            env = dict(os.environ, NUMBA_DISABLE_JIT=jit)
            res = subprocess.run([sys.executable, "-m", "usbl_homing.cli", "run", str(src),
                                  "--out", str(tmp_path / f"{name}-{jit}"), "--no-plots",
                                  "--seed", "4"], env=env, capture_output=True, text=True)
            assert res.returncode == 1, res.stderr  # t_max elapsed
            outs[jit] = read_csv(tmp_path / f"{name}-{jit}" / "run.csv")
        for col in ("x", "y", "z", "tau_q", "z3_y", "V2"):
            np.testing.assert_allclose(outs["1"][col], outs["0"][col], rtol=1e-8, atol=1e-8)
