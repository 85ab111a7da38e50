"""Nothing lost, nothing silently wrong: every field through one table, clean one-line
refusals of hostile input, atomic run outputs, and campaigns that keep their work through
kills, signals, resumes and runs that cannot be set up."""

import json
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from usbl_homing.campaigns.campaign import run_campaign, run_seed
from usbl_homing.cli import main
from usbl_homing.io.output import read_csv_table
from usbl_homing.scenario import (FIELD, FIELDS, ScenarioError, load_scenario, preset_text,
                                  reference_markdown)

ROOT = Path(__file__).resolve().parents[1]


def data(name="paper-1"):
    return tomllib.loads(preset_text(name))


def refused(d, field):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(d)
    msg = str(exc.value)
    assert msg.startswith(field), msg
    assert "\n" not in msg
    return msg


def edit(d, path, value):
    sec, key = path.split(".")
    d.setdefault(sec, {})[key] = value
    return d


HOSTILE = [
    ("target.position_ned_m", [float("inf"), 0.0, 0.0]),
    ("initial.velocity_body_mps", [0.0, float("inf"), 0.0]),
    ("simulation.stop_radius_m", float("inf")),
    ("controller.K2", [-1e308, 1e-3, 1e-3]),
    ("controller.K3", [1e308, 1.0, 1.0]),
    ("controller.k1", 1e308),
    ("controller.desired_speed_mps", 1e-308),
    ("simulation.t_max_s", 1e300),
    ("simulation.t_max_s", float("inf")),
    ("simulation.log_every", float("inf")),
    ("simulation.log_every", 1e300),
    ("simulation.dt_s", 1e-9),
    ("array.radius_m", 1e-200),
    ("array.preset", ["hemisphere17"]),
    ("vehicle.weight_N", "text"),
    ("current.velocity_ned_mps", [0.0, float("nan"), 0.0]),
    ("observer.k_obs", 1e308),
]


@pytest.mark.parametrize("path,value", HOSTILE, ids=[f"{p}={v!r}"[:40] for p, v in HOSTILE])
def test_hostile_values_are_refused_naming_the_field(path, value):
    refused(edit(data(), path, value), path)


SAMPLED_HOSTILE = [
    ("simulation.control_period_s", float("inf")),
    ("usbl.ping_period_s", 1e300),
    ("usbl.gate_max_rejections", float("inf")),
    ("usbl.misalignment_deg", [0.0, float("inf"), 0.0]),
]


@pytest.mark.parametrize("path,value", SAMPLED_HOSTILE, ids=[p for p, _ in SAMPLED_HOSTILE])
def test_hostile_sampled_values_are_refused(path, value):
    refused(edit(data("paper-3"), path, value), path)


def test_every_field_declared_once_and_the_reference_is_current():
    keys = [f.key for f in FIELDS]
    assert len(keys) == len(set(keys))
    for f in FIELDS:
        if f.kind in ("number", "integer", "vector", "matrix3"):
            assert f.low is not None and f.high is not None, f.key  # nothing unbounded
    doc = (ROOT / "docs" / "scenario-reference.md").read_text()
    assert doc == reference_markdown(), "regenerate docs/scenario-reference.md"


def test_every_preset_key_is_a_declared_field():
    from usbl_homing.scenario import scenario_presets
    for name in scenario_presets():
        for sec, table in data(name).items():
            if isinstance(table, dict) and sec != "random":
                for key in table:
                    assert f"{sec}.{key}" in FIELD, (name, sec, key)


def test_a_key_the_mode_ignores_is_refused():
    refused(edit(data(), "simulation.control_period_s", 0.1), "simulation.control_period_s")
    refused(edit(data(), "sensors.dvl_sigma_mps", 0.01), "sensors.dvl_sigma_mps")
    load_scenario(edit(data(), "usbl.gate", "none"))  # a default changes nothing: accepted


def test_informational_mass_is_gone_and_says_what_to_use():
    msg = refused(edit(data(), "vehicle.mass_kg", 5000.0), "vehicle.mass_kg")
    assert "rigid_body_mass_kg" in msg and "added_mass_kg" in msg


def test_rigid_body_plus_added_mass_is_the_mass_matrix():
    d = data()
    base = load_scenario(d).vehicle
    d["vehicle"]["rigid_body_mass_kg"] = [5000.0, 5000.0, 5000.0]
    d["vehicle"]["added_mass_kg"] = (np.diag(base.M) - 5000.0).tolist()
    sc = load_scenario(d)
    np.testing.assert_allclose(sc.vehicle.M, base.M, rtol=1e-12)
    d["vehicle"].pop("added_mass_kg")
    refused(d, "vehicle.added_mass_kg")


def test_binary_and_utf16_files_are_one_line_errors(tmp_path, capsys):
    for name, payload in (("bin.toml", bytes(range(256))),
                          ("u16.toml", preset_text("paper-1").encode("utf-16"))):
        path = tmp_path / name
        path.write_bytes(payload)
        assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "UTF-8" in err


def test_drawn_current_uses_the_current_stop_radius_and_keeps_the_vertical_part():
    d = data("monte-carlo")
    d["current"]["velocity_ned_mps"] = [0.0, 0.0, 0.0]
    d["controller"]["current"] = "none"
    sc = load_scenario(d)
    assert sc.stop_radius == pytest.approx(sc.vehicle.r_min(2.0, with_current=True))
    d = data("monte-carlo")
    d["current"]["velocity_ned_mps"] = [0.0, 0.0, 0.3]
    from usbl_homing.engine.runner import draw_random
    drawn_sc, drawn = draw_random(load_scenario(d), np.random.default_rng(1))
    assert drawn_sc.current_ned[2] == 0.3
    assert np.hypot(*drawn_sc.current_ned[:2]) == pytest.approx(drawn["current_speed_mps"][0])
    d["random"]["current_speed_mps"] = {"uniform": [0.0, 1.99]}  # sqrt(1.99² + 0.3²) > 2
    refused(d, "random.current_speed_mps")


def test_polar_start_relative_to_the_target():
    d = data("monte-carlo")
    d["random"].pop("initial_position_ned_m")
    d["random"]["start_range_m"] = {"uniform": [300.0, 300.0]}
    d["random"]["start_bearing_deg"] = {"uniform": [0.0, 360.0]}
    d["random"]["start_elevation_deg"] = {"uniform": [-10.0, 10.0]}
    from usbl_homing.engine.runner import draw_random
    sc = load_scenario(d)
    rng = np.random.default_rng(4)
    for _ in range(20):
        s2, drawn = draw_random(sc, rng)
        rel = s2.position0_ned - s2.target_ned
        assert np.linalg.norm(rel) == pytest.approx(300.0, rel=1e-12)
        b = np.rad2deg(np.arctan2(rel[1], rel[0])) % 360.0
        assert b == pytest.approx(drawn["start_bearing_deg"][0] % 360.0, abs=1e-9)
        assert np.rad2deg(np.arcsin(-rel[2] / 300.0)) == pytest.approx(
            drawn["start_elevation_deg"][0], abs=1e-9)


def test_huge_gauss_markov_and_run_lengths_refused_before_allocating():
    d = data("paper-2")
    d["current"] = {"model": "gauss-markov", "velocity_ned_mps": [0.0, -1.0, 0.0],
                    "sample_period_s": 1e-3}
    refused(d, "current.sample_period_s")
    d = edit(data(), "simulation.t_max_s", 1e7)
    d["simulation"]["dt_s"] = 1e-5
    d["simulation"].pop("control_period_s")
    refused(d, "simulation.t_max_s")


# ---------------------------------------------------------------- run outputs

def test_rerun_replaces_every_file_and_refuses_foreign_dirs(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "close-range", "--out", str(out)]) == 0
    assert (out / "trajectory.png").exists()
    assert main(["run", "close-range", "--out", str(out), "--no-plots"]) == 0
    assert sorted(p.name for p in out.iterdir() if p.name != ".usbl-homing-manifest.json") == [
        "run.csv", "scenario.toml", "summary.json"]  # no stale PNG (the manifest: the output contract's)
    (out / "notes.txt").write_text("mine")
    assert main(["run", "close-range", "--out", str(out)]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"
    assert main(["run", "close-range", "--out", ""]) == 2


def test_a_crash_while_writing_leaves_the_previous_run(tmp_path, monkeypatch):
    import usbl_homing.io.output as output
    out = tmp_path / "r"
    assert main(["run", "close-range", "--out", str(out), "--no-plots"]) == 0
    before = (out / "run.csv").read_bytes()

    def boom(path, data, **kw):
        raise OSError("disk full")

    monkeypatch.setattr(output, "write_json", boom)
    with pytest.raises(OSError):
        output.write_run(out, __import__("usbl_homing.engine.runner", fromlist=["x"]).simulate(
            load_scenario("close-range")), plots=False)
    assert (out / "run.csv").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]  # no temporary left


# ---------------------------------------------------------------- campaigns

def short(t_max=150.0):
    d = data("monte-carlo")
    d["simulation"]["t_max_s"] = t_max
    return d


def comparable(rows):
    return sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in rows),
                  key=lambda r: r["run"])


def test_lazy_seeds_equal_spawned_ones():
    children = np.random.SeedSequence(7).spawn(50)
    for k in (0, 1, 17, 49):
        assert run_seed(7, k) == int(children[k].generate_state(1, np.uint64)[0])


def test_kill_then_resume_equals_an_uninterrupted_campaign(tmp_path):
    src = tmp_path / "mc.toml"
    src.write_text(preset_text("monte-carlo").replace("t_max_s = 1500.0", "t_max_s = 150.0"))
    out = tmp_path / "c"
    args = [sys.executable, "-m", "usbl_homing.cli", "campaign", str(src), "--runs", "40",
            "--seed", "3", "--out", str(out), "--no-plots", "--no-progress", "--workers", "2"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    table = out / "campaign.csv"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if table.exists() and table.read_text().count("\n") >= 4:  # header + 3 rows
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = read_csv_table(table)
    assert 3 <= len(kept) < 40  # the finished rows survived a kill
    # a different seed or run count is refused, clearly
    assert main(["campaign", str(src), "--runs", "41", "--seed", "3", "--out", str(out),
                 "--resume", "--no-progress", "--no-plots"]) == 2
    assert main(["campaign", str(src), "--runs", "40", "--seed", "3", "--out", str(out),
                 "--no-progress", "--no-plots"]) == 2  # exists: needs --resume
    assert main(["campaign", str(src), "--runs", "40", "--seed", "3", "--out", str(out),
                 "--resume", "--no-progress", "--no-plots", "--workers", "2"]) == 0
    resumed = read_csv_table(table)
    assert sorted(r["run"] for r in resumed) == list(range(40))
    whole = run_campaign(str(src), 40, seed=3, workers=2, progress=False).rows
    assert comparable(resumed) == comparable(whole)
    agg = json.loads((out / "campaign.json").read_text())
    assert agg["runs_done"] == 40 and agg["resumed"] is True


def test_sigterm_behaves_as_ctrl_c(tmp_path):
    out = tmp_path / "c"
    proc = subprocess.Popen([sys.executable, "-m", "usbl_homing.cli", "campaign", "monte-carlo",
                             "--runs", "3000", "--out", str(out), "--no-plots", "--no-progress",
                             "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    table = out / "campaign.csv"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if table.exists() and table.read_text().count("\n") >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    agg = json.loads((out / "campaign.json").read_text())
    assert agg["interrupted"] is True
    assert agg["runs_done"] == len(read_csv_table(table)) >= 2


def test_a_run_that_cannot_be_set_up_is_an_invalid_row():
    d = short(50.0)
    d["random"]["initial_position_ned_m"] = {"uniform": [[490.0, 490.0, 490.0],
                                                         [510.0, 510.0, 510.0]]}
    res = run_campaign(d, 12, seed=2, workers=2, progress=False, sample=0)
    assert len(res.rows) == 12
    bad = [r for r in res.rows if r["status"] == "invalid"]
    assert bad and all("drawn start" in r["message"] for r in bad)
    assert res.aggregates["status_counts"]["invalid"] == len(bad)
    # arrivals only count; the interval is over the runs that ended
    assert res.aggregates["arrived"] == sum(r["status"] == "arrived" for r in res.rows)


def test_campaign_out_checked_before_any_run(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    t = time.time()
    assert main(["campaign", "paper-3", "--runs", "100", "--out", str(f)]) == 2
    assert time.time() - t < 10
    assert "--out" in capsys.readouterr().err
    t = time.time()
    assert main(["campaign", "paper-3", "--runs", "1000000000", "--out",
                 str(tmp_path / "big"), "--no-progress"]) == 2  # lazily seeded, refused fast
    assert time.time() - t < 10
    assert "--runs" in capsys.readouterr().err


@pytest.mark.parametrize("address", ["tcp://", "tcp://host", "tcp://host:99999", "http://h:1",
                                     "tcp://a b:80"])
def test_malformed_scheduler_refused(tmp_path, capsys, address):
    assert main(["campaign", "paper-3", "--runs", "2", "--out", str(tmp_path / "x"),
                 "--scheduler", address]) == 2
    assert "--scheduler" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_log_period_inf_refused(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["campaign", "paper-3", "--runs", "2", "--out", str(tmp_path / "x"),
              "--log-period", "inf"])
    assert exc.value.code == 2
    assert "--log-period" in capsys.readouterr().err


def test_npz_log_is_the_csv_log_exactly(tmp_path):
    from usbl_homing.io.output import read_run
    assert main(["run", "close-range", "--out", str(tmp_path / "c"), "--no-plots"]) == 0
    assert main(["run", "close-range", "--out", str(tmp_path / "n"), "--no-plots",
                 "--log-format", "npz"]) == 0
    a, b = read_run(tmp_path / "c"), read_run(tmp_path / "n")
    assert list(a) == list(b)
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_a_scheduler_that_never_answers_is_a_clear_error_after_a_timeout(tmp_path):
    pytest.importorskip("distributed")
    import socket
    import threading
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    port = srv.getsockname()[1]
    held = []
    stop = threading.Event()

    def accept_and_stay_silent():
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    th = threading.Thread(target=accept_and_stay_silent, daemon=True)
    th.start()
    try:
        t = time.time()
        with pytest.raises(ScenarioError, match=r"--scheduler: cannot reach .* within 2 s"):
            run_campaign(short(), 4, seed=1, scheduler=f"tcp://127.0.0.1:{port}",
                         progress=False, out_dir=tmp_path / "c", timeout_s=2.0)
        assert time.time() - t < 60
    finally:
        stop.set()
        th.join()
        for c in held:
            c.close()
        srv.close()


def test_a_chunk_lost_on_the_cluster_stops_the_campaign_with_its_rows(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import usbl_homing.campaigns.campaign as campaign
    original = campaign.run_chunk

    def flaky(source, items, keep, log_period):
        if any(k == 5 for k, _ in items):
            raise RuntimeError("worker lost")  # every retry fails too
        return original(source, items, keep, log_period)

    monkeypatch.setattr(campaign, "run_chunk", flaky)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        with pytest.raises(campaign.CampaignStopped, match="finished rows are kept"):
            run_campaign(short(60.0), 8, seed=1, client=client, chunk_size=1, progress=False,
                         out_dir=tmp_path / "c")
    kept = read_csv_table(tmp_path / "c" / "campaign.csv")
    assert kept and 5 not in {r["run"] for r in kept}
