"""The command line in a researcher's scripts (issue 23, item 4): --json, global options after
the subcommand, one-line warnings, `paper`'s exit code, no bare lines on stdout, and the
import cost of a call."""

import json
import os
import re
import subprocess
import sys
import warnings

import pytest

from usbl_homing import cli
from usbl_homing.cli import main
from usbl_homing.scenario import preset_text

BARE = re.compile(r"^[\w.-]+:\s*$")  # a line that is only a label, like "batista2009:"


def short(tmp_path, name="paper-1", t_max=5.0, extra=""):
    src = tmp_path / f"{name}-short.toml"
    text = preset_text(name).replace("t_max_s = 1500.0", f"t_max_s = {t_max}")
    src.write_text(text + extra)
    return src


def one_json(out):
    """stdout is exactly one JSON object (one line)."""
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


def test_run_json_is_one_object_with_status_range_and_files(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["run", str(short(tmp_path)), "--out", str(out), "--no-plots", "--json"])
    obj = one_json(capsys.readouterr().out)
    summary = json.loads((out / "summary.json").read_text())
    assert code == obj["exit_code"] == 1  # t_max elapsed: timeout
    assert obj["status"] == summary["status"] == "timeout"
    assert obj["final_true_range_m"] == summary["final_true_range_m"] > 0
    assert obj["out"] == str(out)
    assert str(out / "run.csv") in obj["files"] and str(out / "summary.json") in obj["files"]
    assert all(os.path.exists(p) for p in obj["files"])


def test_quiet_after_the_subcommand(tmp_path, capsys):
    src = short(tmp_path)
    assert main(["run", str(src), "--out", str(tmp_path / "a"), "--no-plots", "-q"]) == 1
    assert capsys.readouterr().out == ""
    assert main(["-q", "run", str(src), "--out", str(tmp_path / "b"), "--no-plots"]) == 1
    assert capsys.readouterr().out == ""
    assert main(["run", str(src), "--out", str(tmp_path / "c"), "--no-plots"]) == 1
    line = capsys.readouterr().out
    assert line.startswith("paper-1: timeout") and line.count("\n") == 1
    assert main(["scenarios", "--quiet"]) == 0  # accepted by every subcommand
    capsys.readouterr()


def test_json_error_is_one_object_and_exit_2(tmp_path, capsys):
    code = main(["run", "paper-9", "--out", str(tmp_path / "o"), "--json"])
    captured = capsys.readouterr()
    obj = one_json(captured.out)
    assert code == obj["exit_code"] == 2 and obj["status"] == "error"
    assert "paper-9" in obj["error"] and captured.err.startswith("usbl-homing: error: paper-9")


def test_campaign_json_counts_and_files(tmp_path, capsys):
    src = short(tmp_path, "monte-carlo", t_max=10.0)
    out = tmp_path / "mc"
    code = main(["campaign", str(src), "--runs", "3", "--out", str(out), "--no-plots",
                 "--no-progress", "--json"])
    obj = one_json(capsys.readouterr().out)
    agg = json.loads((out / "campaign.json").read_text())
    assert code == obj["exit_code"] == 0
    assert obj["runs_done"] == obj["runs_planned"] == 3
    assert obj["status_counts"] == agg["status_counts"]
    assert sum(obj["status_counts"].values()) == 3
    assert str(out / "campaign.csv") in obj["files"] and str(out / "campaign.json") in obj["files"]


def test_compare_stdout_has_no_bare_lines_and_json(tmp_path, capsys):
    src = short(tmp_path, "monte-carlo", t_max=10.0)
    args = ["compare", str(src), "--laws", "batista2009,pure-pursuit", "--runs", "2",
            "--no-plots"]
    assert main([*args, "--out", str(tmp_path / "c1")]) == 0
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert not [ln for ln in lines if BARE.match(ln)], captured.out
    assert lines[-1].startswith("monte-carlo: compared batista2009, pure-pursuit on 2 paired")
    # the per-law progress labels went to stderr
    assert "batista2009" in captured.err
    assert main([*args, "--out", str(tmp_path / "c2"), "--json", "-q"]) == 0
    obj = one_json(capsys.readouterr().out)
    assert set(obj["per_law"]) == {"batista2009", "pure-pursuit"}
    assert all(sum(a["status_counts"].values()) == 2 for a in obj["per_law"].values())
    assert str(tmp_path / "c2" / "compare.json") in obj["files"]


# ---------------------------------------------------------------- warnings

def test_warning_format_is_one_line_and_restored():
    saved = warnings.formatwarning
    with cli._one_line_warnings():
        text = warnings.formatwarning(UserWarning("W = 1 N differs\nfrom B = 2 N"), UserWarning,
                                      "/somewhere/scenario.py", 123, "warnings.warn(msg)")
    assert text == "usbl-homing: warning: W = 1 N differs from B = 2 N\n"
    assert warnings.formatwarning is saved


def test_warnings_come_out_as_one_line_from_the_command(tmp_path):
    src = short(tmp_path, extra="")
    src.write_text(src.read_text().replace('preset = "npsauv2"',
                                           'preset = "npsauv2"\nbuoyancy_N = 53500.0'))
    res = subprocess.run([sys.executable, "-m", "usbl_homing.cli", "run", str(src), "--out",
                          str(tmp_path / "o"), "--no-plots", "-q"], capture_output=True,
                         text=True, env={**os.environ, "PYTHONWARNINGS": "default"})
    assert res.returncode == 1, res.stderr
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert err and all(ln.startswith("usbl-homing: warning: ") for ln in err), res.stderr
    assert any("buoyancy" in ln or "B " in ln for ln in err)


# ---------------------------------------------------------------- paper's exit code

@pytest.mark.parametrize("statuses, code", [
    (("arrived", "arrived", "stopped-short"), 0),  # paper-3 stops short by design
    (("arrived", "arrived", "arrived"), 0),
    (("arrived", "timeout", "stopped-short"), 1),
    (("stopped-short", "arrived", "stopped-short"), 1),  # paper-1 has no noise: must arrive
    (("arrived", "arrived", "diverged"), 1)])
def test_paper_exits_0_on_the_documented_outcomes(tmp_path, monkeypatch, capsys, statuses,
                                                  code):
    exit_of = {"arrived": 0, "stopped-short": 1, "timeout": 1, "diverged": 3}
    ran = list(statuses) * 2

    def fake_run(args):  # what _cmd_run leaves behind: summary.json, its exit code
        status = ran.pop(0)
        os.makedirs(args.out)
        with open(os.path.join(args.out, "summary.json"), "w") as fh:
            json.dump({"status": status}, fh)
        return exit_of[status]

    monkeypatch.setattr(cli, "_cmd_run", fake_run)
    assert main(["paper", "--out", str(tmp_path / "p")]) == code
    line = capsys.readouterr().out.strip()
    assert line.startswith("paper: 3/3 simulations run") and "\n" not in line
    assert main(["paper", "--out", str(tmp_path / "q"), "--json"]) == code
    obj = one_json(capsys.readouterr().out)
    assert obj["exit_code"] == code and obj["as_documented"] == (code == 0)
    assert [r["status"] for r in obj["runs"]] == list(statuses)


def test_paper_outcomes_are_documented():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "outputs.md").read_text()
    for name, outcomes in cli.PAPER_OUTCOMES.items():
        assert re.search(rf"`{name}`[^\n]*{' or '.join(f'`{o}`' for o in outcomes)}", doc), name


# ---------------------------------------------------------------- the import cost

HEAVY = ("numpy", "numba", "matplotlib", "scipy", "dask", "distributed")


@pytest.mark.parametrize("argv", [["--version"], ["scenarios"], ["vehicles"],
                                  ["show", "paper-1"], ["run", "--help"]])
def test_light_commands_import_nothing_heavy(argv):
    code = ("import sys\nfrom usbl_homing.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & set(" + repr(HEAVY) + ")),"
            " file=sys.stderr)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip().splitlines()[-1] == "[]", res.stderr
