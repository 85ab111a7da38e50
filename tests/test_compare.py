"""usbl-homing compare: pairing by construction, the reference law's rows equal a plain
campaign, the paired tests against closed forms and scipy, files, CLI, resume, bad input."""

import json
import math
import sys
import tomllib

import numpy as np
import pytest
from scipy.stats import binomtest, wilcoxon

from usbl_homing.campaigns.campaign import run_campaign, run_seed
from usbl_homing.cli import main
from usbl_homing.campaigns.compare import law_source, paired_stats, parse_laws, run_compare, write_compare
from usbl_homing.io.output import read_csv_table
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import ScenarioError, load_scenario, preset_text

LAWS = ["batista2009", "pure-pursuit", "ilos", "alos"]


def short_source(t_max=120.0):
    data = tomllib.loads(preset_text("monte-carlo").replace("t_max_s = 1500.0",
                                                            f"t_max_s = {t_max}"))
    data["name"] = "monte-carlo-short"
    return data


def comparable(row):
    return {k: v for k, v in row.items() if k not in ("wall_time_s", "law")}


@pytest.fixture(scope="module")
def small():
    return run_compare(short_source(), LAWS, 4, seed=3, workers=2, sample=2, progress=False)


def test_pairing_same_draws_and_seeds_run_by_run(small):
    drawn = [k for k in small.campaigns["batista2009"].rows[0] if k.startswith(("initial_",
                                                                                "current_"))]
    assert len(drawn) == 8  # position (3), attitude (3), current speed and direction
    for k in range(4):
        rows = [small.campaigns[law].rows[k] for law in LAWS]
        assert all(r["run"] == k and r["seed"] == run_seed(3, k) for r in rows)
        for key in drawn:
            assert len({r[key] for r in rows}) == 1, key
    # the drawn plant (±20 % parameters) is the same too: run 0 of each law, directly
    vehicles = [simulate(load_scenario(law_source(short_source(20.0), law)),
                         seed=run_seed(3, 0)).plant_vehicle for law in LAWS]
    for v in vehicles[1:]:
        assert np.array_equal(v.M, vehicles[0].M) and np.array_equal(v.J, vehicles[0].J)
        assert np.array_equal(v.linear_damping, vehicles[0].linear_damping)
    # the kept trajectories start at the same place
    starts = [small.campaigns[law].positions[0][0, 1:4] for law in LAWS]
    assert all(np.array_equal(s, starts[0]) for s in starts)
    # and the laws do differ
    assert len({small.campaigns[law].rows[0]["path_length_m"] for law in LAWS}) == 4


def test_reference_rows_equal_a_plain_campaign(small):
    plain = run_campaign(short_source(), 4, seed=3, workers=1, sample=0, progress=False)
    ours = small.campaigns["batista2009"].rows
    assert [comparable(r) for r in ours] == [comparable(r) for r in plain.rows]


def rows_of(statuses, times=None):
    times = times or [100.0] * len(statuses)
    return [{"run": k, "status": s, "time_to_reach_s": t if s == "arrived" else None,
             "t_final": t if t else 100.0}
            for k, (s, t) in enumerate(zip(statuses, times))]


def test_mcnemar_on_a_hand_made_table():
    A, S, T = "arrived", "stopped-short", "timeout"
    # pairs: 5 both, 6 reference only, 1 other only, 2 neither, 1 interrupted (left out)
    ref = [A] * 5 + [A] * 6 + [S] * 1 + [T] * 2 + ["interrupted"]
    oth = [A] * 5 + [S, T, S, T, S, S] + [A] + [S, T] + [A]
    p = paired_stats(rows_of(ref), rows_of(oth))
    m = p["mcnemar"]
    assert (p["pairs"], m["both_arrived"], m["reference_only"], m["other_only"],
            m["neither"]) == (14, 5, 6, 1, 2)
    closed = 2 * sum(math.comb(7, k) for k in range(0, 2)) / 2 ** 7  # exact two-sided, b = 1
    assert m["p_value"] == pytest.approx(closed, rel=1e-12)
    assert m["p_value"] == pytest.approx(binomtest(1, 7, 0.5).pvalue, rel=1e-12)
    # no discordant pair: no evidence either way
    assert paired_stats(rows_of([A, T]), rows_of([A, T]))["mcnemar"]["p_value"] == 1.0


def test_wilcoxon_on_a_hand_made_table():
    A, T = "arrived", "timeout"
    t_ref = [400.0, 410.0, 500.0, 450.0, 430.0, 600.0, None]
    t_oth = [420.0, 400.0, 530.0, 490.0, 480.0, None, 300.0]
    p = paired_stats(rows_of([A] * 6 + [T], t_ref), rows_of([A] * 5 + [T, A], t_oth))
    w = p["wilcoxon_time_to_reach"]
    diffs = [20.0, -10.0, 30.0, 40.0, 50.0]  # other - reference where both arrived
    assert w["n"] == 5 and w["median_difference_s"] == 30.0
    ref = wilcoxon(diffs)
    assert w["statistic"] == pytest.approx(ref.statistic) and w["p_value"] == pytest.approx(
        ref.pvalue)
    # exact null distribution by hand: W = sum of ranks of the negative differences = 1;
    # P(W <= 1) = 2/32 for n = 5, two-sided 4/32
    assert w["statistic"] == 1.0 and w["p_value"] == pytest.approx(4 / 32)


def test_files_and_figure(small, tmp_path):
    summary = write_compare(tmp_path, small)
    rows = read_csv_table(tmp_path / "compare.csv")
    assert [r["law"] for r in rows] == [law for law in LAWS for _ in range(4)]
    on_disk = json.loads((tmp_path / "compare.json").read_text())
    assert on_disk["reference"] == "batista2009"
    assert set(on_disk["per_law"]) == set(LAWS) and set(on_disk["paired_vs_reference"]) == set(
        LAWS[1:])
    for law in LAWS:
        agg = on_disk["per_law"][law]
        counts = agg["status_counts"]
        assert sum(counts.values()) == 4
        assert agg["arrived"] == sum(r["status"] == "arrived" for r in rows if r["law"] == law)
        lo, hi = agg["success_rate_ci95"]
        assert 0.0 <= lo <= (agg["success_rate"] or 0.0) <= hi <= 1.0
    assert summary["per_law"]["ilos"]["runs_done"] == 4
    assert (tmp_path / "compare.png").stat().st_size > 10_000
    # every gain each law flew with: the paper's law its k1, K2, K3, k_obs; a baseline every
    # [baseline] key, equal to what its kernel got (designed here: the coupled autopilots)
    from usbl_homing.control.baselines import BASELINE_KEYS

    g = on_disk["per_law"]["batista2009"]["gains"]
    sc = small.campaigns["batista2009"].scenario
    assert g["k1"] == sc.gains.k1 and np.array_equal(g["K3"], sc.gains.K3)
    for law in LAWS[1:]:
        g = on_disk["per_law"][law]["gains"]
        kernel = small.campaigns[law].scenario.baseline
        assert set(g) == set(BASELINE_KEYS)
        assert g["heading_kv"] == kernel.heading_kv != 0.0
        assert g["max_crab_deg"] == pytest.approx(20.0)


def test_cli_end_to_end_and_resume(tmp_path, capsys):
    src = tmp_path / "short.toml"
    src.write_text(preset_text("monte-carlo").replace("t_max_s = 1500.0", "t_max_s = 60.0"))
    out = tmp_path / "cmp"
    args = ["compare", str(src), "--laws", "batista2009,alos", "--runs", "3", "--seed", "2",
            "--workers", "1", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "paired tests against batista2009" in text and "alos" in text
    first = read_csv_table(out / "compare.csv")
    assert len(first) == 6 and (out / "campaigns" / "alos" / "campaign.csv").is_file()
    assert main(args) == 2  # the campaigns are there: refuse to overwrite
    assert "--resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0  # nothing left to run: the same rows
    again = read_csv_table(out / "compare.csv")
    assert [comparable(r) for r in again] == [comparable(r) for r in first]


@pytest.mark.parametrize("argv, match", [
    (["--laws", "batista2009,los"], "--laws: unknown law 'los'"),
    (["--laws", "ilos,ilos"], "--laws: each law once"),
    (["--laws", ""], "--laws: give at least one"),
])
def test_bad_laws_are_refused(tmp_path, capsys, argv, match):
    code = main(["compare", "monte-carlo", "--runs", "2", "--out", str(tmp_path / "x"),
                 "--no-progress", *argv])
    assert code == 2 and match in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_continuous_scenario_is_refused_naming_the_field(tmp_path, capsys):
    code = main(["compare", "paper-1", "--runs", "2", "--out", str(tmp_path / "x"),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "controller.law: 'pure-pursuit' runs in sampled mode only" in err


def test_missing_scipy_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "scipy.stats", None)  # import scipy.stats fails
    with pytest.raises(ScenarioError, match=r"usbl-homing\[compare\]"):
        run_compare(short_source(), LAWS, 1, progress=False)


def test_parse_laws_keeps_the_order():
    assert parse_laws(" ilos , batista2009") == ["ilos", "batista2009"]


def test_compare_on_a_dask_cluster_equals_local(small):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        res = run_compare(short_source(), ["batista2009", "alos"], 4, seed=3,
                          scheduler=cluster.scheduler_address, sample=0, progress=False)
    for law in ("batista2009", "alos"):
        assert [comparable(r) for r in res.campaigns[law].rows] == [
            comparable(r) for r in small.campaigns[law].rows]


def test_interrupt_keeps_finished_runs_starts_no_further_law_and_resume_completes(
        small, tmp_path, monkeypatch):
    import usbl_homing.campaigns.compare as compare

    real = compare.run_campaign

    def interrupting(source, *args, **kw):
        if source["controller"]["law"] == "pure-pursuit":  # Ctrl-C after its second run
            seen = []

            def on_row(row):
                seen.append(row)
                if len(seen) == 2:
                    raise KeyboardInterrupt
            kw["on_row"] = on_row
            kw["workers"] = 1
        return real(source, *args, **kw)

    monkeypatch.setattr(compare, "run_campaign", interrupting)
    out = tmp_path / "cmp"
    res = run_compare(short_source(), LAWS, 4, seed=3, workers=2, sample=0, out_dir=out,
                      progress=False)
    assert res.interrupted and list(res.campaigns) == ["batista2009", "pure-pursuit"]
    assert 2 <= len(res.campaigns["pure-pursuit"].rows) < 4
    assert write_compare(out, res, plots=False)["interrupted"] is True
    monkeypatch.setattr(compare, "run_campaign", real)
    done = run_compare(short_source(), LAWS, 4, seed=3, workers=2, sample=0, out_dir=out,
                       resume=True, progress=False)
    assert not done.interrupted
    for law in LAWS:
        assert [comparable(r) for r in done.campaigns[law].rows] == [
            comparable(r) for r in small.campaigns[law].rows]


def test_compare_writes_a_self_contained_report(tmp_path):
    """report.html of a comparison: every law's row and the paired tests, no external URL."""
    import re
    from usbl_homing.campaigns.compare import run_compare, write_compare
    import tomllib
    from usbl_homing.scenario import preset_text
    data = tomllib.loads(preset_text("monte-carlo"))
    data["simulation"]["t_max_s"] = 60.0
    res = run_compare(data, ["batista2009", "pure-pursuit"], runs=3, seed=1, progress=False)
    write_compare(tmp_path, res, plots=True)
    page = (tmp_path / "report.html").read_text()
    assert "batista2009" in page and "pure-pursuit" in page and "mcnemar.p_value" in page
    assert not re.search(r"(src|href)=[\"']https?://", page)
    assert "data:image/png;base64," in page
