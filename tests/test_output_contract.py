"""The output contract of every command that writes (run, paper, campaign, compare, export,
replay): the place checked before any work, a user's files never removed or overwritten
(only files listed in the manifest this package wrote are replaced), writes through a
temporary sibling and a rename, no temporary left on any exit path, the directory's mode
kept; and the vehicle file of a campaign found beside its scenario."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from usbl_homing.cli import main
MANIFEST = ".usbl-homing-manifest.json"  # (outdir.MANIFEST)
from usbl_homing.io.output import read_csv_table
from usbl_homing.scenario import load_scenario, preset_text, vehicle_text

ROOT = Path(__file__).resolve().parents[1]
TOPICS_TOML = ROOT / "examples" / "replay-topics.toml"


def one_line_error(capsys, *names):
    err = capsys.readouterr().err
    assert err.startswith("usbl-homing: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for name in names:
        assert name in err, err
    return err


def snapshot(d):
    """Every file under d with its bytes (what a refusal must leave as it was)."""
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(Path(d).rglob("*"))
            if p.is_file()}


def temporaries(parent):
    return [p.name for p in Path(parent).rglob("*") if ".tmp-" in p.name or ".old-" in p.name
            or "staging" in p.name]


def short_mc(t_max=60.0):
    return preset_text("monte-carlo").replace("t_max_s = 1500.0", f"t_max_s = {t_max}")


# ---------------------------------------------------------------- 1: run

@pytest.mark.parametrize("mine", ["holiday.png", "run.csv", "summary.json", "sub/notes.txt"])
def test_run_never_replaces_a_users_file(tmp_path, capsys, mine):
    """A directory without this package's manifest is not a previous run, whatever its files
    are named (today a *.png or an output's name was taken for one and swapped away)."""
    d = tmp_path / "d"
    (d / mine).parent.mkdir(parents=True)
    (d / mine).write_bytes(b"mine \x00\x01")
    before = snapshot(d)
    assert main(["run", "close-range", "--out", str(d), "--no-plots"]) == 2
    one_line_error(capsys, "--out", mine.split("/")[0])
    assert snapshot(d) == before
    assert temporaries(tmp_path) == []


def test_a_previous_run_is_replaced_and_a_file_added_to_it_is_refused(tmp_path, capsys):
    d = tmp_path / "d"
    assert main(["run", "close-range", "--out", str(d)]) == 0
    manifest = json.loads((d / MANIFEST).read_text())
    assert sorted(manifest["files"]) == sorted(p.name for p in d.iterdir()
                                               if p.name != MANIFEST)
    assert main(["run", "close-range", "--out", str(d), "--no-plots"]) == 0
    assert sorted(p.name for p in d.iterdir()) == [MANIFEST, "run.csv", "scenario.toml",
                                                  "summary.json"]
    (d / "holiday.png").write_bytes(b"mine")  # named like a figure, but not listed
    assert main(["run", "close-range", "--out", str(d), "--no-plots"]) == 2
    one_line_error(capsys, "--out", "holiday.png")
    assert (d / "holiday.png").read_bytes() == b"mine"


def test_paper_refuses_before_running_anything(tmp_path, capsys):
    (tmp_path / "paper-2").mkdir()
    (tmp_path / "paper-2" / "mine.txt").write_text("x")
    t = time.time()
    assert main(["paper", "--out", str(tmp_path)]) == 2
    assert time.time() - t < 20
    one_line_error(capsys, "--out", "mine.txt")
    assert not (tmp_path / "paper-1").exists()  # nothing ran


# ---------------------------------------------------------------- 25: mode, temporaries

def test_a_replaced_run_directory_keeps_its_mode_and_a_new_one_gets_the_umasks(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    os.chmod(d, 0o750)
    assert main(["run", "close-range", "--out", str(d), "--no-plots"]) == 0
    assert d.stat().st_mode & 0o777 == 0o750  # was 0700 (mkdtemp's)
    old = os.umask(0o022)
    try:
        assert main(["run", "close-range", "--out", str(tmp_path / "new"), "--no-plots"]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o755
    assert (tmp_path / "new" / "run.csv").stat().st_mode & 0o777 == 0o644


def _dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temporaries_of_a_killed_writer_are_removed_by_the_next_write(tmp_path):
    """SIGKILL cannot be caught: what a killed writer leaves (its temporary beside DIR, the
    previous DIR moved aside) is cleaned up, and the previous run put back, by the next
    write to DIR."""
    d = tmp_path / "d"
    assert main(["run", "close-range", "--out", str(d), "--no-plots"]) == 0
    pid = _dead_pid()
    left = tmp_path / f".d.tmp-{pid}-abc"
    left.mkdir()
    (left / "run.csv").write_text("half")
    aside = tmp_path / f".d.old-{pid}-xyz"  # killed between the two renames: DIR is away
    aside.mkdir()
    os.replace(d, aside / "d")
    assert main(["run", "close-range", "--out", str(d), "--no-plots"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_sigkill_while_writing_leaves_nothing_after_the_next_run(tmp_path):
    d = tmp_path / "d"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    proc = subprocess.Popen([sys.executable, "-m", "usbl_homing.cli", "run", "paper-1",
                             "--out", str(d)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not temporaries(tmp_path):
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    assert main(["run", "close-range", "--out", str(d), "--no-plots"]) == 0
    assert temporaries(tmp_path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_sigterm_during_run_writes_the_partial_run(tmp_path, monkeypatch):
    """As Ctrl-C does: status interrupted, exit 130, the files complete (was exit 143 and
    nothing written). The signal is sent to this process once the simulation has begun."""
    import threading

    import usbl_homing.engine.runner as runner

    started = threading.Event()
    real = runner.simulate
    monkeypatch.setattr(runner, "simulate",
                        lambda *a, **k: started.set() or real(*a, **k))
    src = tmp_path / "far.toml"  # 400 km to go: 2e7 steps, far longer than the signal takes
    src.write_text(preset_text("paper-1").replace("position_ned_m = [500.0, 500.0, 500.0]",
                                                  "position_ned_m = [3e5, 3e5, 500.0]")
                   .replace("t_max_s = 1500.0", "t_max_s = 200000.0")
                   .replace("log_every = 10 ", "log_every = 10000 "))

    def terminate():
        if started.wait(120):
            time.sleep(0.5)
            os.kill(os.getpid(), signal.SIGTERM)

    def unhandled(signum, frame):  # what SIGTERM does to a command that does not handle it
        raise SystemExit(143)

    previous = signal.signal(signal.SIGTERM, unhandled)
    th = threading.Thread(target=terminate, daemon=True)
    th.start()
    t = time.time()
    try:
        code = main(["run", str(src), "--out", str(tmp_path / "d"), "--no-plots"])
    finally:
        th.join()
        signal.signal(signal.SIGTERM, previous)
    assert code == 130
    assert time.time() - t < 60  # stopped, not run to its end
    summary = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["t_final"] < 200000.0
    assert temporaries(tmp_path) == []


# ---------------------------------------------------------------- 23: the place, first

def test_a_place_under_a_file_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    import usbl_homing.engine.runner as runner

    calls = []
    real = runner.simulate
    monkeypatch.setattr(runner, "simulate", lambda *a, **k: calls.append(1) or real(*a, **k))
    (tmp_path / "f").write_text("x")
    assert main(["run", "close-range", "--out", str(tmp_path / "f" / "sub")]) == 2
    one_line_error(capsys, "--out", "is a file")
    assert main(["run", "close-range", "--out", str(tmp_path / "f")]) == 2
    one_line_error(capsys, "--out", "not a directory")
    assert calls == []


def test_an_unwritable_place_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    import usbl_homing.engine.runner as runner

    calls = []
    real = runner.simulate
    monkeypatch.setattr(runner, "simulate", lambda *a, **k: calls.append(1) or real(*a, **k))
    if os.geteuid() == 0:  # root writes through permissions: a place the kernel refuses
        place = Path("/sys/usbl-homing-test-out")
        if not (place.parent.is_dir() and _mkdir_fails(place)):
            pytest.skip("no unwritable place for root here")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        os.chmod(ro, 0o555)
        place = ro / "out"
    assert main(["run", "close-range", "--out", str(place)]) == 2
    one_line_error(capsys, "--out", "cannot be written")
    assert calls == []


def _mkdir_fails(p):
    try:
        p.mkdir()
    except OSError:
        return True
    p.rmdir()
    return False


def test_a_full_disk_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    import usbl_homing.io.outdir as outdir
    import usbl_homing.engine.runner as runner

    calls = []
    real = runner.simulate
    monkeypatch.setattr(runner, "simulate", lambda *a, **k: calls.append(1) or real(*a, **k))
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(outdir.shutil, "disk_usage",
                        lambda p: usage._replace(free=100_000))  # 100 kB free
    assert main(["run", "paper-1", "--out", str(tmp_path / "d")]) == 2
    err = one_line_error(capsys, "--out", "free")
    assert "MB" in err  # the estimate: paper-1's 45818 rows are about 4 MB
    assert calls == []


def test_a_write_that_fails_midway_names_out_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    import usbl_homing.io.output as output

    def full(path, traj, engine="auto"):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(output, "write_csv", full)
    assert main(["run", "close-range", "--out", str(tmp_path / "d"), "--no-plots"]) == 2
    one_line_error(capsys, "--out", "No space left")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- 22: presets and dirs

def test_a_directory_named_like_a_preset_does_not_shadow_it(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "close-range", "--out", "close-range", "--no-plots"]) == 0
    assert main(["run", "close-range", "--out", "close-range", "--no-plots"]) == 0
    # a file of that name is reached by an explicit path
    (tmp_path / "paper-1").write_text(preset_text("close-range").replace(
        'name = "close-range"', 'name = "mine"'))
    assert load_scenario("./paper-1").name == "mine"
    assert load_scenario("paper-1").name == "paper-1"


def test_a_campaign_in_a_directory_named_like_its_preset_resumes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["campaign", "close-range", "--runs", "2", "--out", "close-range", "--no-plots",
            "--no-progress", "--workers", "1"]
    assert main(args) == 0
    assert main(args + ["--resume"]) == 0
    assert len(read_csv_table(tmp_path / "close-range" / "campaign.csv")) == 2


# ---------------------------------------------------------------- 25: the scheduler

def test_a_closed_scheduler_port_is_reported_quickly_and_leaves_no_files(tmp_path, capsys):
    pytest.importorskip("distributed")
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    out = tmp_path / "o"
    args = ["campaign", "close-range", "--runs", "2", "--out", str(out), "--no-progress",
            "--no-plots", "--workers", "1"]
    t = time.time()
    assert main(args + ["--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert time.time() - t < 6  # was 30 s
    one_line_error(capsys, "--scheduler")
    assert not out.exists() or list(out.iterdir()) == []
    assert main(args) == 0  # was: "holds a campaign already"


# ---------------------------------------------------------------- 3: compare

@pytest.mark.parametrize("mine", ["compare.csv", "compare.json", "report.html", "notes.txt"])
def test_compare_never_overwrites_a_users_file(tmp_path, capsys, mine):
    src = tmp_path / "mc.toml"
    src.write_text(short_mc())
    out = tmp_path / "cmp"
    out.mkdir()
    (out / mine).write_text("mine")
    assert main(["compare", str(src), "--laws", "batista2009,alos", "--runs", "2",
                 "--workers", "1", "--out", str(out), "--no-progress", "--no-plots"]) == 2
    one_line_error(capsys, "--out", mine)
    assert snapshot(out) == {mine: b"mine"}  # nothing ran, nothing written


def test_compare_rewrites_its_own_files(tmp_path):
    src = tmp_path / "mc.toml"
    src.write_text(short_mc())
    out = tmp_path / "cmp"
    args = ["compare", str(src), "--laws", "batista2009,alos", "--runs", "2", "--workers",
            "1", "--out", str(out), "--no-progress", "--no-plots"]
    assert main(args) == 0
    assert main(args + ["--resume"]) == 0
    assert len(read_csv_table(out / "compare.csv")) == 4
    assert temporaries(tmp_path) == []


# ---------------------------------------------------------------- 4: vehicle.file

def _scenario_with_vehicle_file(tmp_path):
    """s/mc.toml flies s/v.toml (REMUS 100); the working directory holds another v.toml
    (NPS AUV II), which must not be taken."""
    s = tmp_path / "s"
    s.mkdir()
    (s / "v.toml").write_text(vehicle_text("remus100"))
    text = short_mc().replace('preset = "npsauv2"', 'file = "v.toml"')
    assert 'file = "v.toml"' in text
    (s / "mc.toml").write_text(text)
    work = tmp_path / "work"
    work.mkdir()
    (work / "v.toml").write_text(vehicle_text("npsauv2"))
    return s / "mc.toml", work


def test_campaign_and_compare_read_the_vehicle_file_beside_the_scenario(tmp_path,
                                                                         monkeypatch):
    from usbl_homing.campaigns.campaign import run_campaign
    from usbl_homing.campaigns.compare import run_compare

    src, work = _scenario_with_vehicle_file(tmp_path)
    want = load_scenario(src).r_min  # a path: vehicle.file beside it
    other = load_scenario(tomllib.loads(short_mc())).r_min
    assert abs(want - other) > 1.0  # REMUS 100 1.10 m, NPS AUV II 4.18 m
    monkeypatch.chdir(work)
    rows = run_campaign(str(src), 2, seed=1, workers=1, progress=False, sample=0).rows
    assert [r["r_min_m"] for r in rows] == [want, want]
    res = run_compare(str(src), ["batista2009", "alos"], 2, seed=1, workers=1, sample=0,
                      progress=False)
    assert {r["r_min_m"] for r in res.rows} == {want}


def test_a_dask_worker_flies_the_campaigns_vehicle_whatever_its_directory(tmp_path,
                                                                          monkeypatch):
    """What a worker receives (run_chunk's arguments) carries the vehicle file's text: a
    worker in a directory holding another file of that name flies the campaign's."""
    from usbl_homing.campaigns.campaign import run_chunk, run_seed, scenario_input

    src, work = _scenario_with_vehicle_file(tmp_path)
    inp = scenario_input(str(src))
    monkeypatch.chdir(work)
    out = run_chunk(inp.source, [(0, run_seed(1, 0))], set(), None, inp.portable())
    assert out[0][0]["r_min_m"] == load_scenario(src).r_min


# ---------------------------------------------------------------- 2 and 23: replay

@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    pytest.importorskip("rosbags")
    from usbl_homing.io.interop.rosbag import export_rosbag2
    from usbl_homing.io.output import write_run
    from usbl_homing.engine.runner import simulate

    tmp = tmp_path_factory.mktemp("bag")
    sc = load_scenario("paper-1")
    write_run(tmp / "run", simulate(sc), plots=False)
    export_rosbag2(tmp / "run", tmp / "bag")
    return tmp / "bag"


def replay_args(bag, out):
    return ["replay", str(bag), "--topics", str(TOPICS_TOML), "--scenario", "paper-1",
            "--out", str(out)]


@pytest.mark.parametrize("mine", ["replay_bag/notes.txt", "replay.csv", "replay.json"])
def test_replay_never_removes_or_overwrites_a_users_file(bag, tmp_path, capsys, mine):
    out = tmp_path / "r"
    (out / mine).parent.mkdir(parents=True, exist_ok=True)
    (out / mine).write_text("mine")
    assert main(replay_args(bag, out)) == 2
    one_line_error(capsys, "--out", mine.split("/")[0])
    assert snapshot(out) == {mine: b"mine"}


def test_replay_rewrites_its_own_output_and_refuses_a_file_before_replaying(
        bag, tmp_path, capsys, monkeypatch):
    out = tmp_path / "r"
    assert main(replay_args(bag, out)) == 0
    assert main(replay_args(bag, out)) == 0  # its own files: replaced whole
    assert (out / "replay_bag").is_dir() and (out / MANIFEST).is_file()
    import usbl_homing.io.interop.replay as replay

    calls = []
    real = replay.replay
    monkeypatch.setattr(replay, "replay", lambda *a: calls.append(1) or real(*a))
    (tmp_path / "f").write_text("x")
    assert main(replay_args(bag, tmp_path / "f")) == 2
    one_line_error(capsys, "--out", "not a directory")
    assert calls == []
    assert temporaries(tmp_path) == []


# ---------------------------------------------------------------- 19: export

@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from usbl_homing.io.output import write_run
    from usbl_homing.engine.runner import simulate

    tmp = tmp_path_factory.mktemp("run")
    write_run(tmp / "run", simulate(load_scenario("close-range")), plots=False)
    return tmp / "run"


def _cut(text):
    lines = text.splitlines(keepends=True)
    return "".join(lines[:5]) + lines[5][:20]


DAMAGE = {
    "cut mid-line": ("run.csv", lambda t: _cut(t)),
    "garbage row": ("run.csv", lambda t: t + "1,2,zz,4\n"),
    "header only": ("run.csv", lambda t: t.splitlines(keepends=True)[0]),
    "empty": ("run.csv", lambda t: ""),
    "binary": ("run.csv", lambda t: b"\xff\xfe\x00\x81" * 50),
    "corrupt summary.json": ("summary.json", lambda t: t[: len(t) // 2]),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_export_of_a_damaged_run_is_one_line(run_dir, tmp_path, capsys, case):
    pytest.importorskip("rosbags")
    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    name, damage = DAMAGE[case]
    text = damage((d / name).read_text())
    (d / name).write_bytes(text if isinstance(text, bytes) else text.encode())
    if name == "summary.json":
        (d / "summary.json").write_text('{"scenario": ')  # no preset named: read, damaged
    code = main(["export", str(d), "--format", "rosbag2", "--out", str(tmp_path / "bag")])
    assert code == 2
    one_line_error(capsys, "RUN_DIR", name)
    assert not (tmp_path / "bag").exists() and temporaries(tmp_path) == []


def test_export_of_a_campaign_with_a_stray_or_damaged_file_is_one_line(tmp_path, capsys):
    pytest.importorskip("rosbags")
    src = tmp_path / "mc.toml"
    src.write_text(short_mc(20.0))
    camp = tmp_path / "camp"
    assert main(["campaign", str(src), "--runs", "2", "--out", str(camp), "--log-period",
                 "5", "--no-plots", "--no-progress", "--workers", "1"]) == 0
    (camp / "runs" / "run-old.csv").write_text("x")
    assert main(["export", str(camp), "--format", "rosbag2", "--out",
                 str(tmp_path / "bag")]) == 2
    one_line_error(capsys, "RUN_DIR", "run-old.csv")
    (camp / "runs" / "run-old.csv").unlink()
    with open(camp / "campaign.csv", "a") as fh:
        fh.write("zz,1,2\n")
    assert main(["export", str(camp), "--format", "rosbag2", "--out",
                 str(tmp_path / "bag")]) == 2
    one_line_error(capsys, "RUN_DIR", "campaign.csv")


def test_export_reads_a_run_written_as_npz(tmp_path):
    pytest.importorskip("rosbags")
    from usbl_homing.io.interop.rosbag import read_messages

    assert main(["run", "close-range", "--out", str(tmp_path / "n"), "--no-plots",
                 "--log-format", "npz"]) == 0
    assert main(["run", "close-range", "--out", str(tmp_path / "c"), "--no-plots"]) == 0
    for name in ("n", "c"):
        assert main(["export", str(tmp_path / name), "--format", "rosbag2", "--out",
                     str(tmp_path / f"bag-{name}")]) == 0
    a = read_messages(tmp_path / "bag-n", ["/odom"])
    b = read_messages(tmp_path / "bag-c", ["/odom"])
    assert len(a["/odom"][1]) == len(b["/odom"][1]) > 10
    pa = np.array([m.pose.pose.position.x for _, m in a["/odom"][1]])
    pb = np.array([m.pose.pose.position.x for _, m in b["/odom"][1]])
    assert np.array_equal(pa, pb)  # npz and %.17g text read back to the same doubles


def test_export_refuses_an_existing_out_before_reading(run_dir, tmp_path, capsys):
    pytest.importorskip("rosbags")
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "mine").write_text("x")
    assert main(["export", str(run_dir), "--format", "rosbag2", "--out",
                 str(tmp_path / "bag")]) == 2
    one_line_error(capsys, "--out", "exists")
    assert snapshot(tmp_path / "bag") == {"mine": b"x"}


def test_a_run_is_never_written_over_a_campaign(tmp_path, capsys):
    """The campaign's files are this package's, but a run replaces its directory whole: a
    mistyped --out must not swap a campaign away."""
    src = tmp_path / "mc.toml"
    src.write_text(short_mc(20.0))
    camp = tmp_path / "c"
    assert main(["campaign", str(src), "--runs", "2", "--out", str(camp), "--no-plots",
                 "--no-progress", "--workers", "1"]) == 0
    before = snapshot(camp)
    assert main(["run", "close-range", "--out", str(camp), "--no-plots"]) == 2
    one_line_error(capsys, "--out", "campaign")
    assert main(["replay", "BAG-that-does-not-matter", "--topics", str(TOPICS_TOML),
                 "--scenario", "close-range", "--out", str(camp)]) == 2
    capsys.readouterr()
    assert {k: v for k, v in snapshot(camp).items() if k != ".usbl-homing.lock"} == {
        k: v for k, v in before.items() if k != ".usbl-homing.lock"}
