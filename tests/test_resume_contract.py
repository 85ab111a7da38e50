"""The resume contract of a campaign: a lock (one writer at a time), a fingerprint of every
input (the scenario, every file it names, the package version) checked on --resume, the
header and every row of campaign.csv checked, and a refusal in one line of anything that
does not match; and a Dask campaign that stops when its workers are gone."""

import csv
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from usbl_homing.campaigns.campaign import run_campaign
from usbl_homing.cli import main
from usbl_homing.io.output import read_csv_table
from usbl_homing.scenario import preset_text, vehicle_text

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT / "src"))


def short_mc(t_max=40.0):
    return preset_text("monte-carlo").replace("t_max_s = 1500.0", f"t_max_s = {t_max}")


def comparable(rows):
    return sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in rows),
                  key=lambda r: r["run"])


def one_line_error(capsys, *names):
    err = capsys.readouterr().err
    assert err.startswith("usbl-homing: error: ") and err.count("\n") == 1, err
    for name in names:
        assert name in err, err
    return err


def args(src, out, runs=6, *extra):
    return ["campaign", str(src), "--runs", str(runs), "--seed", "4", "--out", str(out),
            "--no-plots", "--no-progress", "--workers", "1", *extra]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 6-run campaign, and its rows."""
    tmp = tmp_path_factory.mktemp("camp")
    src = tmp / "mc.toml"
    src.write_text(short_mc())
    assert main(args(src, tmp / "c")) == 0
    return src, tmp / "c", read_csv_table(tmp / "c" / "campaign.csv")


def copy_of(finished, tmp_path):
    import shutil

    src, camp, rows = finished
    shutil.copytree(camp, tmp_path / "c")
    return src, tmp_path / "c", rows


def lines(path):
    return path.read_text().splitlines(keepends=True)


# ---------------------------------------------------------------- 5: the fingerprint

def test_resume_refuses_an_edited_vehicle_file(tmp_path, capsys):
    """Kill (here: stop) a campaign, change the vehicle file, resume: refused in one line
    naming vehicle.file (was: exit 0, rows of two vehicles in one table)."""
    (tmp_path / "v.toml").write_text(vehicle_text("remus100"))
    src = tmp_path / "mc.toml"
    src.write_text(short_mc().replace('preset = "npsauv2"', 'file = "v.toml"'))
    out = tmp_path / "c"
    seen = []

    def stop_after_one(row):
        seen.append(row)
        raise KeyboardInterrupt

    res = run_campaign(str(src), 6, seed=4, workers=1, progress=False, sample=0,
                       out_dir=out, on_row=stop_after_one)
    assert res.interrupted and len(read_csv_table(out / "campaign.csv")) >= 1
    text = (tmp_path / "v.toml").read_text()
    edited = text.replace("linear_damping = [0.00389, 57.2,", "linear_damping = [0.00389, 80.0,")
    assert edited != text
    (tmp_path / "v.toml").write_text(edited)
    assert main(args(src, out, 6, "--resume")) == 2
    one_line_error(capsys, "--resume", "vehicle.file", "v.toml", "changed")
    (tmp_path / "v.toml").write_text(text)  # the same bytes again: resumes
    assert main(args(src, out, 6, "--resume")) == 0
    assert len(read_csv_table(out / "campaign.csv")) == 6


def test_resume_refuses_another_package_version_or_scenario(finished, tmp_path, capsys):
    src, out, rows = copy_of(finished, tmp_path)
    settings = out / "campaign-settings.json"
    good = settings.read_text()
    data = json.loads(good)
    data["inputs"]["version"] = "0.0.1"
    settings.write_text(json.dumps(data))
    assert main(args(src, out, 6, "--resume")) == 2
    one_line_error(capsys, "--resume", "0.0.1")
    data = json.loads(good)
    data.pop("inputs")  # an earlier version's settings: no fingerprint
    settings.write_text(json.dumps(data))
    assert main(args(src, out, 6, "--resume")) == 2
    one_line_error(capsys, "--resume", "fingerprint")
    settings.write_text(good)
    assert main(args(src, out, 6, "--resume")) == 0
    assert comparable(read_csv_table(out / "campaign.csv")) == comparable(rows)


# ---------------------------------------------------------------- 6: the lock

def test_two_resumes_into_one_directory_one_is_refused(tmp_path, capsys):
    src = tmp_path / "mc.toml"
    src.write_text(short_mc(150.0))
    out = tmp_path / "c"
    first = subprocess.Popen([sys.executable, "-m", "usbl_homing.cli", *args(src, out, 400)],
                             env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        table = out / "campaign.csv"
        while time.time() < deadline and first.poll() is None:
            if table.exists() and table.read_text().count("\n") >= 2:
                break
            time.sleep(0.05)
        assert first.poll() is None
        t = time.time()
        assert main(args(src, out, 400, "--resume")) == 2  # while the first one writes
        assert time.time() - t < 15
        one_line_error(capsys, "--resume", "another usbl-homing process", str(first.pid))
        assert main(args(src, out, 400)) == 2  # and a fresh one: a campaign is there
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    rows = read_csv_table(out / "campaign.csv")
    assert len({r["run"] for r in rows}) == len(rows)  # no run twice


# ---------------------------------------------------------------- 7: the header

def test_a_zero_byte_table_is_resumed_with_its_header(finished, tmp_path):
    src, out, rows = copy_of(finished, tmp_path)
    (out / "campaign.csv").write_bytes(b"")  # a kill before the header was flushed
    assert main(args(src, out, 6, "--resume")) == 0
    assert lines(out / "campaign.csv")[0] == lines(finished[1] / "campaign.csv")[0]
    assert comparable(read_csv_table(out / "campaign.csv")) == comparable(rows)


def _resave(path, order, keep_rows):
    """campaign.csv as another tool re-saves it: columns in ``order``, the first rows."""
    table = list(csv.DictReader(io.StringIO(path.read_text())))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=order, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in table[:keep_rows]:
        w.writerow(row)
    path.write_text(buf.getvalue())


@pytest.mark.parametrize("change", ["reordered", "dropped"])
def test_a_table_with_reordered_or_dropped_columns_is_refused(finished, tmp_path, capsys,
                                                              change):
    src, out, rows = copy_of(finished, tmp_path)
    header = lines(out / "campaign.csv")[0].strip().split(",")
    order = header[:2] + [header[3], header[2]] + header[4:] if change == "reordered" else \
        [c for c in header if c != "final_range_m"]
    _resave(out / "campaign.csv", order, 3)
    before = (out / "campaign.csv").read_bytes()
    assert main(args(src, out, 6, "--resume")) == 2
    one_line_error(capsys, "--resume", "header")
    assert (out / "campaign.csv").read_bytes() == before  # nothing appended


# ---------------------------------------------------------------- 18: damaged files

def _damage(out, case):
    table = out / "campaign.csv"
    text = table.read_text()
    head, *body = text.splitlines(keepends=True)
    if case == "short row":
        table.write_text(head + body[0] + "3,1,arrived\n")
    elif case == "garbage row":
        table.write_text(head + body[0] + ",".join(["zz"] * head.count(",")) + ",zz\n")
    elif case == "repeated header":
        table.write_text(head + body[0] + head + body[1])
    elif case == "binary junk":
        table.write_bytes((head + body[0]).encode() + b"\xff\xfe\x81\x00junk\n")
    elif case == "repeated row":
        table.write_text(head + body[0] + body[0])
    elif case == "foreign run":
        table.write_text(head + body[0].replace(body[0].split(",")[0], "99", 1))
    elif case == "a number with a control byte":  # found by the fuzz of test_fuzz.py
        cells = body[0].split(",")
        k = head.split(",").index("final_true_range_m")
        cells[k] += "\x01"
        table.write_text(head + ",".join(cells) + "".join(body[1:]))
    elif case == "corrupt settings":
        settings = out / "campaign-settings.json"
        settings.write_bytes(settings.read_bytes()[:40])
    elif case == "settings not an object":
        (out / "campaign-settings.json").write_text("[1, 2]")
    elif case == "binary settings":
        (out / "campaign-settings.json").write_bytes(b"\xff\xfe\x00\x01")


DAMAGES = ["short row", "garbage row", "repeated header", "binary junk", "repeated row",
           "foreign run", "a number with a control byte", "corrupt settings",
           "settings not an object", "binary settings"]


@pytest.mark.parametrize("case", DAMAGES)
def test_resume_of_a_damaged_campaign_is_one_line(finished, tmp_path, capsys, case):
    src, out, rows = copy_of(finished, tmp_path)
    _damage(out, case)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert main(args(src, out, 6, "--resume")) == 2
    one_line_error(capsys, "--resume")
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert {k: v for k, v in after.items() if k != ".usbl-homing.lock"} == {
        k: v for k, v in before.items() if k != ".usbl-homing.lock"}


def test_a_line_cut_by_a_kill_is_still_dropped_and_rerun(finished, tmp_path):
    src, out, rows = copy_of(finished, tmp_path)
    text = (out / "campaign.csv").read_text()
    (out / "campaign.csv").write_text(text[: len(text) - 200])  # the last row cut
    assert main(args(src, out, 6, "--resume")) == 0
    assert comparable(read_csv_table(out / "campaign.csv")) == comparable(rows)


# ---------------------------------------------------------------- 12: Dask without workers

def test_a_dask_campaign_stops_when_every_worker_is_gone(tmp_path):
    distributed = pytest.importorskip("distributed")
    from usbl_homing.campaigns.campaign import CampaignStopped

    src = tmp_path / "mc.toml"
    src.write_text(short_mc(300.0))
    first = threading.Event()
    box = {}
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        def go():
            try:
                box["result"] = run_campaign(str(src), 400, seed=1, progress=False, sample=0,
                                             scheduler=cluster.scheduler_address,
                                             chunk_size=1, worker_wait_s=3.0,
                                             on_row=lambda row: first.set())
            except CampaignStopped as exc:
                box["stopped"] = exc

        th = threading.Thread(target=go, daemon=True)
        th.start()
        assert first.wait(180)
        cluster.scale(0)  # every worker gone
        th.join(60)
        assert not th.is_alive()  # was: waits forever
    assert "no Dask worker" in str(box["stopped"])


def test_a_dask_campaign_without_workers_honours_ctrl_c(tmp_path):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "c"
    with distributed.LocalCluster(n_workers=0, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        proc = subprocess.Popen([sys.executable, "-m", "usbl_homing.cli", "campaign",
                                 "close-range", "--runs", "4", "--out", str(out),
                                 "--no-plots", "--no-progress", "--scheduler",
                                 cluster.scheduler_address], env=ENV,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 60
        while time.time() < deadline and not (out / "campaign.csv").exists():
            time.sleep(0.05)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        try:
            stdout, stderr = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            pytest.fail("the campaign ignored Ctrl-C")
    assert proc.returncode == 130, stderr
    assert json.loads((out / "campaign.json").read_text())["interrupted"] is True
