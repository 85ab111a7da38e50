"""Monte Carlo campaigns: reproducibility, the Dask backend, the success interval,
interruption, and bad arguments."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.stats import binomtest

from usbl_homing.campaigns.campaign import run_campaign, run_seeds, success_interval, write_campaign
from usbl_homing.cli import main
from usbl_homing.io.output import read_csv_table
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import load_scenario, preset_text

SHORT = "t_max_s = 1500.0"


def short_source(t_max=200.0):
    import tomllib
    data = tomllib.loads(preset_text("monte-carlo").replace(SHORT, f"t_max_s = {t_max}"))
    return data


def comparable(row):
    return {k: v for k, v in row.items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def small_campaign():
    return run_campaign(short_source(), 6, seed=5, workers=2, progress=False)


def test_seeds_are_spawned_and_distinct():
    s = run_seeds(5, 100)
    assert len(set(s)) == 100
    assert s[:3] == run_seeds(5, 3)  # a longer campaign extends a shorter one
    assert s != run_seeds(6, 100)
    child = np.random.SeedSequence(5).spawn(2)[1]
    assert s[1] == int(child.generate_state(1, np.uint64)[0])


def test_run_k_equals_a_single_run_with_its_seed(small_campaign):
    sc = load_scenario(short_source())
    seeds = run_seeds(5, 6)
    for k in (0, 3, 5):
        row = small_campaign.rows[k]
        assert row["run"] == k and row["seed"] == seeds[k]
        traj = simulate(sc, seed=seeds[k])
        from usbl_homing.campaigns.campaign import flatten
        single = {"run": k, **flatten(traj.summary(), traj.drawn)}
        assert comparable(single) == comparable(row)  # bit for bit: == on floats


def test_run_k_equals_the_cli_run(small_campaign, tmp_path):
    src = tmp_path / "mc.toml"
    src.write_text(preset_text("monte-carlo").replace(SHORT, "t_max_s = 200.0"))
    k = 2
    seed = small_campaign.rows[k]["seed"]
    assert main(["run", str(src), "--out", str(tmp_path / "r"), "--seed", str(seed),
                 "--no-plots"]) in (0, 1)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    row = small_campaign.rows[k]
    assert summary["t_final"] == row["t_final"]
    assert summary["final_true_range_m"] == row["final_true_range_m"]
    assert summary["control_effort"]["tau_q"] == row["control_effort.tau_q"]


def test_draws_follow_the_random_table(small_campaign):
    rows = run_campaign(short_source(5.0), 60, seed=2, workers=2, progress=False,
                        sample=0).rows
    pos = np.array([[r[f"initial_position_ned_m_{i}"] for i in range(3)] for r in rows])
    assert np.all(pos >= [-100, -100, 20]) and np.all(pos <= [100, 100, 100])
    assert pos[:, 0].std() > 40  # U(-100, 100): std 57.7
    speed = np.array([r["current_speed_mps"] for r in rows])
    assert np.all((speed >= 0) & (speed <= 1.2))
    yaw = np.array([r["initial_euler_deg_2"] for r in rows])
    assert yaw.min() < -120 and yaw.max() > 120


def test_files_of_a_campaign(small_campaign, tmp_path):
    write_campaign(tmp_path, small_campaign)
    rows = read_csv_table(tmp_path / "campaign.csv")
    assert len(rows) == 6
    assert [r["run"] for r in rows] == list(range(6))
    for back, orig in zip(rows, small_campaign.rows):
        assert back["seed"] == orig["seed"]
        assert back["path_length_m"] == orig["path_length_m"]  # full precision
        assert back["current_speed_mps"] == orig["current_speed_mps"]
    agg = json.loads((tmp_path / "campaign.json").read_text())
    assert agg["runs_done"] == 6 and agg["runs_planned"] == 6
    k = sum(r["reached"] for r in small_campaign.rows)
    assert agg["arrived"] == k == agg["status_counts"]["arrived"]
    lo, hi = agg["success_rate_ci95"]
    assert lo <= k / 6 <= hi
    t = [r["path_length_m"] for r in small_campaign.rows]
    assert agg["path_length_m"]["p50"] == pytest.approx(np.percentile(t, 50))
    for name in ("trajectories.png", "metrics.png"):
        assert (tmp_path / name).stat().st_size > 5000


def test_success_interval_is_wilson_and_covers_the_truth():
    for k, n in ((0, 10), (3, 10), (10, 10), (512, 1000), (37, 40)):
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        np.testing.assert_allclose(success_interval(k, n), (ref.low, ref.high), atol=1e-12)
    # coverage on a synthetic campaign: p = 0.9, n = 200, 4000 repetitions
    rng = np.random.default_rng(11)
    p, n = 0.9, 200
    ks = rng.binomial(n, p, size=4000)
    covered = np.mean([lo <= p <= hi for lo, hi in (success_interval(k, n) for k in ks)])
    assert 0.93 <= covered <= 0.97


def test_interrupting_keeps_the_finished_rows(tmp_path):
    seen = []

    def stop_after_four(row):
        seen.append(row["run"])
        if len(seen) == 4:
            raise KeyboardInterrupt

    res = run_campaign(short_source(), 40, seed=1, workers=2, progress=False,
                       on_row=stop_after_four)
    assert res.interrupted
    assert 4 <= len(res.rows) < 40
    assert res.aggregates["interrupted"] and res.aggregates["runs_done"] == len(res.rows)
    seeds = run_seeds(1, 40)
    for row in res.rows:
        assert row["seed"] == seeds[row["run"]]
    write_campaign(tmp_path, res, plots=False)
    assert len(read_csv_table(tmp_path / "campaign.csv")) == len(res.rows)


def test_ctrl_c_on_the_command_line(tmp_path):
    """SIGINT to a running `usbl-homing campaign`: exit 130, the finished rows on disk."""
    src = tmp_path / "mc.toml"
    src.write_text(preset_text("monte-carlo"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "usbl_homing.cli", "campaign", str(src),
                             "--runs", "2000", "--out", str(out), "--no-plots", "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait for the progress bar to show finished runs
    deadline = time.time() + 120
    buf = ""
    while time.time() < deadline:
        chunk = os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
        buf += chunk
        done = [int(n) for n in re.findall(r"arrived \d+/(\d+)", buf)]
        if done and max(done) >= 3:
            break
        if proc.poll() is not None:
            break
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout
    rows = read_csv_table(out / "campaign.csv")
    assert 3 <= len(rows) < 2000
    agg = json.loads((out / "campaign.json").read_text())
    assert agg["interrupted"] is True and agg["runs_done"] == len(rows)
    # the runs in flight finished and were written: batches start in order, so the runs on
    # disk are runs 0..n-1 with no gap (a dropped run would leave one)
    assert sorted(int(r["run"]) for r in rows) == list(range(len(rows)))


BAD = [
    (["--runs", "0"], "--runs"),
    (["--runs", "ten"], "--runs"),
    (["--runs", "5", "--seed", "-1"], "--seed"),
    (["--runs", "5", "--workers", "0"], "--workers"),
    (["--runs", "5", "--scheduler", "localhost:8786"], "--scheduler"),
    (["--runs", "5", "--log-period", "-1"], "--log-period"),
    (["--runs", "5", "--sample", "-2"], "--sample"),
]


@pytest.mark.parametrize("args,field", BAD, ids=[b[1] + str(i) for i, b in enumerate(BAD)])
def test_bad_campaign_arguments(tmp_path, capsys, args, field):
    try:
        code = main(["campaign", "monte-carlo", "--out", str(tmp_path / "o"), *args])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert field in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_bad_random_table_refused(tmp_path, capsys):
    text = preset_text("monte-carlo")
    for old, new, field in (
            ("current_speed_mps = { uniform = [0.0, 1.2] }",
             "current_speed_mps = { uniform = [0.0, 2.5] }", "random.current_speed_mps"),
            ("current_speed_mps = { uniform = [0.0, 1.2] }",
             "current_speed_mps = { normal = [0.5, 0.1] }", "random.current_speed_mps"),
            ("current_direction_deg = { uniform = [0.0, 360.0] }",
             "current_direction_deg = { uniform = [360.0, 0.0] }", "random.current_direction_deg"),
            ("current_direction_deg = { uniform = [0.0, 360.0] }",
             "current_direction_deg = { triangular = [0.0, 360.0] }",
             "random.current_direction_deg"),
            ("\n[random]", "\n[random]\nsound_speed = { uniform = [1400.0, 1600.0] }",
             "random.sound_speed"),
            ("initial_euler_deg = { uniform = [[-5.0, -5.0, -180.0], [5.0, 5.0, 180.0]] }",
             "initial_euler_deg = { uniform = [[-5.0, -5.0], [5.0, 5.0]] }",
             "random.initial_euler_deg")):
        assert old in text
        path = tmp_path / "bad.toml"
        path.write_text(text.replace(old, new))
        assert main(["campaign", str(path), "--runs", "2", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert field in err and "Traceback" not in err


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None)
    yield cluster
    cluster.close()


def test_dask_campaign_equals_local(small_campaign, dask_cluster):
    res = run_campaign(short_source(), 6, seed=5, scheduler=dask_cluster.scheduler_address,
                       progress=False, chunk_size=2)
    assert not res.interrupted
    assert res.aggregates["backend"] == "dask"
    assert [comparable(r) for r in res.rows] == [comparable(r) for r in small_campaign.rows]


def test_dask_campaign_from_the_command_line(dask_cluster, tmp_path, small_campaign):
    src = tmp_path / "mc.toml"
    src.write_text(preset_text("monte-carlo").replace(SHORT, "t_max_s = 200.0"))
    code = main(["campaign", str(src), "--runs", "6", "--seed", "5", "--scheduler",
                 dask_cluster.scheduler_address, "--out", str(tmp_path / "d"), "--no-plots",
                 "--no-progress"])
    assert code == 0
    rows = sorted(read_csv_table(tmp_path / "d" / "campaign.csv"), key=lambda r: r["run"])
    assert [r["path_length_m"] for r in rows] == [r["path_length_m"] for r in small_campaign.rows]


def test_unreachable_scheduler_is_a_clean_error(capsys, tmp_path):
    pytest.importorskip("distributed")
    code = main(["campaign", "monte-carlo", "--runs", "2", "--scheduler", "tcp://127.0.0.1:9",
                 "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "--scheduler" in err and "Traceback" not in err


def test_opt_in_decimated_logs(tmp_path):
    """--log-period keeps every run's log, one row per period; without it only summaries."""
    res = run_campaign(short_source(60.0), 3, seed=9, workers=2, progress=False,
                       log_period=5.0)
    write_campaign(tmp_path, res, plots=False)
    from usbl_homing.io.output import read_csv
    for k in range(3):
        cols = read_csv(tmp_path / "runs" / f"run-{k}.csv")
        np.testing.assert_allclose(np.diff(cols["t"]), 5.0)
        assert cols["t"][-1] == pytest.approx(60.0)
    res = run_campaign(short_source(60.0), 2, seed=9, workers=2, progress=False)
    write_campaign(tmp_path / "plain", res, plots=False)
    assert not (tmp_path / "plain" / "runs").exists()
    assert all(v is None or v.shape[0] <= 61 for v in res.positions.values())
