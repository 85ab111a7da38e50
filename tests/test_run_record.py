"""A run directory is a complete record: its scenario.toml (the scenario as given, every file it
names copied beside it, the seed and the version in its header) rebuilds run.csv byte for
byte on the same machine, from the directory alone."""

import json
import tomllib

import pytest

from usbl_homing.cli import main
from usbl_homing.scenario import (load_scenario, preset_text, scenario_presets, toml_text,
                                  vehicle_text)


@pytest.mark.parametrize("name", scenario_presets())
def test_toml_text_reads_back_to_the_same_document(name):
    data = tomllib.loads(preset_text(name))
    assert tomllib.loads(toml_text(data, ["a header"])) == data


def _short(name, t_max, tmp_path, **sections):
    data = tomllib.loads(preset_text(name))
    data["simulation"]["t_max_s"] = t_max
    for sec, keys in sections.items():
        if sec == "vehicle":
            data[sec] = keys  # the vehicle replaced whole (a file instead of the preset)
        else:
            data.setdefault(sec, {}).update(keys)
    path = tmp_path / f"{name}-short.toml"
    path.write_text(toml_text(data))
    return path


def _rebuilds(tmp_path, src, seed):
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["-q", "run", str(src), "--seed", str(seed), "--out", str(first),
                 "--no-plots"]) in (0, 1)
    record = first / "scenario.toml"
    text = record.read_text()
    assert f"seed {seed}" in text.splitlines()[0] and "usbl-homing" in text.splitlines()[0]
    assert main(["-q", "run", str(record), "--seed", str(seed), "--out", str(second),
                 "--no-plots"]) in (0, 1)
    assert (first / "run.csv").read_bytes() == (second / "run.csv").read_bytes()
    a, b = (json.loads((d / "summary.json").read_text()) for d in (first, second))
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    return first


def test_a_continuous_run_rebuilds_from_its_own_directory(tmp_path):
    _rebuilds(tmp_path, _short("paper-1", 20.0, tmp_path), 0)


def test_a_noisy_sampled_run_with_draws_rebuilds_with_its_seed(tmp_path):
    _rebuilds(tmp_path, _short("monte-carlo", 30.0, tmp_path), 3)


def test_a_users_vehicle_file_is_kept_beside_the_record(tmp_path):
    """vehicle.file relative to the scenario: copied into the run directory, and the record
    names the copy, so the directory rebuilds the run wherever it is moved."""
    vehicle = tmp_path / "vehicles" / "my-auv.toml"
    vehicle.parent.mkdir()
    vehicle.write_text(vehicle_text("remus100").replace('name = "remus100"', 'name = "my-auv"'))
    src = _short("monte-carlo", 20.0, tmp_path, vehicle={"file": "vehicles/my-auv.toml"},
                 controller={"k1": 0.1}, uncertainty={"fraction": 0.0})
    first = _rebuilds(tmp_path, src, 1)
    assert (first / "my-auv.toml").read_bytes() == vehicle.read_bytes()
    moved = tmp_path / "moved"
    first.rename(moved)
    sc = load_scenario(str(moved / "scenario.toml"))
    assert sc.vehicle.name == "my-auv" and sc.r_min == load_scenario(str(src)).r_min


def test_export_works_from_the_run_directory_alone(tmp_path):
    pytest.importorskip("rosbags")
    src = _short("paper-1", 5.0, tmp_path, simulation={"mode": "sampled",
                                                        "control_period_s": 0.1})
    data = tomllib.loads(src.read_text())
    data["name"] = "not-a-preset"  # nothing but the directory says where the transponder is
    data["target"]["position_ned_m"] = [450.0, 520.0, 480.0]
    src.write_text(toml_text(data))
    run = tmp_path / "run"
    assert main(["-q", "run", str(src), "--out", str(run), "--no-plots"]) in (0, 1)
    assert main(["export", str(run), "--format", "rosbag2", "--out", str(tmp_path / "bag")]) == 0


def test_a_campaign_directory_keeps_its_scenario_and_run_k_rebuilds_from_it(tmp_path):
    """campaign writes scenario.toml too; `run scenario.toml --seed <run k's seed>` gives run
    k's row (the run-k-equals-run contract, from the campaign's own record)."""
    from usbl_homing.io.output import read_csv_table

    src = _short("monte-carlo", 20.0, tmp_path)
    camp = tmp_path / "camp"
    assert main(["-q", "campaign", str(src), "--runs", "3", "--seed", "5", "--out", str(camp),
                 "--no-plots", "--no-progress"]) == 0
    assert (camp / "scenario.toml").is_file()
    row = read_csv_table(camp / "campaign.csv")[2]
    run = tmp_path / "run2"
    assert main(["-q", "run", str(camp / "scenario.toml"), "--seed", str(int(row["seed"])),
                 "--out", str(run), "--no-plots"]) in (0, 1)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == row["status"]
    assert summary["final_true_range_m"] == row["final_true_range_m"]
