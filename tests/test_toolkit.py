"""The user's toolkit on the command line: vehicle presets listed and shown, an own vehicle
file from a shown preset, --version and --quiet."""

import subprocess
import sys
import tomllib

import numpy as np

from usbl_homing.cli import main
from usbl_homing.scenario import load_scenario, preset_text


def test_vehicles_are_listed_with_size_and_source(capsys):
    assert main(["vehicles"]) == 0
    out = capsys.readouterr().out
    assert "npsauv2" in out and "5.3 m, 5443.4 kg" in out and "Healey" in out
    assert "remus100" in out and "Prestero" in out


def test_a_shown_vehicle_saved_as_a_file_is_the_preset(tmp_path, capsys):
    assert main(["show", "remus100"]) == 0
    (tmp_path / "my-auv.toml").write_text(capsys.readouterr().out)
    text = preset_text("paper-1").replace('preset = "npsauv2"', 'file = "my-auv.toml"')
    (tmp_path / "s.toml").write_text(text)
    mine = load_scenario(tmp_path / "s.toml").vehicle
    ref_data = tomllib.loads(preset_text("paper-1"))
    ref_data["vehicle"] = {"preset": "remus100"}
    ref = load_scenario(ref_data).vehicle
    for attr in ("M", "J", "linear_damping", "quadratic_damping", "r_B", "max_torque_Nm"):
        assert np.array_equal(getattr(mine, attr), getattr(ref, attr))
    assert mine.weight_N == ref.weight_N and mine.max_force_N == ref.max_force_N
    # an edited number is used, an unknown key in the file is refused naming it
    (tmp_path / "my-auv.toml").write_text((tmp_path / "my-auv.toml").read_text().replace(
        "weight_N = 299.0", "weight_N = 301.0"))
    import warnings
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert load_scenario(tmp_path / "s.toml").vehicle.weight_N == 301.0
    (tmp_path / "my-auv.toml").write_text((tmp_path / "my-auv.toml").read_text().replace(
        "\n[model]\n", "\n[model]\ncolour = 3\n", 1))
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "[model].colour" in capsys.readouterr().err


def test_version_and_quiet(tmp_path):
    res = subprocess.run([sys.executable, "-m", "usbl_homing.cli", "--version"],
                         capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.startswith("usbl-homing ")
    res = subprocess.run([sys.executable, "-m", "usbl_homing.cli", "-q", "run", "close-range",
                          "--out", str(tmp_path / "o"), "--no-plots"], capture_output=True,
                         text=True)
    assert res.returncode == 0 and res.stdout == "" and res.stderr == ""
    assert (tmp_path / "o" / "summary.json").exists()


def test_paper_runs_every_simulation_of_the_paper(tmp_path, capsys):
    code = main(["paper", "--out", str(tmp_path / "p")])
    out = capsys.readouterr().out
    import json
    status = {n: json.loads((tmp_path / "p" / n / "summary.json").read_text())["status"]
              for n in ("paper-1", "paper-2", "paper-3")}
    assert status == {"paper-1": "arrived", "paper-2": "arrived", "paper-3": "stopped-short"}
    assert code == 0  # each ran to its documented outcome (docs/outputs.md, "Scripting")
    assert (tmp_path / "p" / "paper-2" / "observer.png").exists()
    assert out.count("\n") == 4  # a line per simulation and the verdict line
