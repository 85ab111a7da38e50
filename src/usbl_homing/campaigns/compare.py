"""Compare homing laws on paired seeds: one campaign per law (``campaign.run_campaign``) of the
same scenario and campaign seed, so run k of every law draws the same start, current,
parameters and noise seed, and differences between rows k are the laws'.

Outputs in DIR: ``compare.csv`` (the campaigns' rows with a ``law`` column), ``compare.json``
(per law: arrivals judged on the true range with their Wilson interval, counts per status,
percentiles of the metrics; paired statistics against the reference law: an exact McNemar
test on arrivals and a Wilcoxon signed-rank test on the time to reach where both arrived),
``compare.png``, and each law's campaign in ``DIR/campaigns/LAW/`` (streamed, resumable).

scipy (the paired tests) is the optional extra ``compare``.
"""

import copy
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..engine.runner import STOPPED
from ..control.baselines import LAWS, gains_used
from .campaign import aggregate, percentiles, run_campaign, write_campaign
from ..scenario import ScenarioError

REFERENCE = "batista2009"
CHANNELS = ("tau_u", "tau_p", "tau_q", "tau_r")
JUDGED_OUT = ("interrupted", "invalid")  # rows without a verdict on the law


def parse_laws(text):
    """``--laws a,b,c``: known laws, each once; returns the list."""
    laws = [s.strip() for s in str(text).split(",") if s.strip()]
    if not laws:
        raise ScenarioError(f"--laws: give at least one of {', '.join(LAWS)}")
    for law in laws:
        if law not in LAWS:
            raise ScenarioError(f"--laws: unknown law {law!r}; allowed: {', '.join(LAWS)}")
    if len(set(laws)) != len(laws):
        raise ScenarioError(f"--laws: each law once, got {text!r}")
    return laws


def _require_scipy():
    try:
        import scipy.stats  # noqa: F401
    except ImportError:
        raise ScenarioError("compare: the paired tests need scipy: pip install "
                            "'usbl-homing[compare]'") from None


def law_source(source, law):
    """The scenario dict with ``controller.law`` set to ``law``."""
    data = copy.deepcopy(source)
    data.setdefault("controller", {})["law"] = law
    return data


def paired_stats(ref_rows, other_rows):
    """Paired statistics of two laws' rows (matched by run index; runs without a verdict in
    either are left out): the exact McNemar test on arrivals (two-sided binomial test of the
    discordant pairs, p = 1/2) and the Wilcoxon signed-rank test on the time to reach where
    both arrived (differences other - reference)."""
    from scipy.stats import binomtest, wilcoxon

    ref = {r["run"]: r for r in ref_rows if r.get("status") not in JUDGED_OUT}
    other = {r["run"]: r for r in other_rows if r.get("status") not in JUDGED_OUT}
    runs = sorted(set(ref) & set(other))
    a = [ref[k]["status"] == "arrived" for k in runs]
    b = [other[k]["status"] == "arrived" for k in runs]
    both = sum(1 for x, y in zip(a, b) if x and y)
    ref_only = sum(1 for x, y in zip(a, b) if x and not y)
    other_only = sum(1 for x, y in zip(a, b) if y and not x)
    neither = len(runs) - both - ref_only - other_only
    discordant = ref_only + other_only
    p_mcnemar = binomtest(ref_only, discordant, 0.5).pvalue if discordant else 1.0

    def signed_rank(diffs):
        diffs = np.asarray(diffs, dtype=float)
        out = {"n": int(diffs.size), "median_difference_s": None, "statistic": None,
               "p_value": None}
        if diffs.size:
            out["median_difference_s"] = float(np.median(diffs))
        if diffs.size and np.any(diffs != 0):
            res = wilcoxon(diffs)
            out["statistic"] = float(res.statistic)
            out["p_value"] = float(res.pvalue)
        return out

    return {"pairs": len(runs),
            "mcnemar": {"both_arrived": both, "reference_only": ref_only,
                        "other_only": other_only, "neither": neither,
                        "p_value": float(p_mcnemar)},
            "wilcoxon_time_to_reach": signed_rank(
                [other[k]["time_to_reach_s"] - ref[k]["time_to_reach_s"]
                 for k, x, y in zip(runs, a, b) if x and y]),
            # the same on the time the vehicle stopped, among runs where both believed they
            # were inside (arrived or stopped-short): informative when arrivals are rare
            "wilcoxon_time_to_stop": signed_rank(
                [other[k]["t_final"] - ref[k]["t_final"] for k in runs
                 if ref[k]["status"] in STOPPED and other[k]["status"] in STOPPED])}


class CompareResult:
    """Per law: its CampaignResult; the paired statistics; and the combined rows."""

    def __init__(self, laws, campaigns, reference, meta):
        self.laws = laws
        self.campaigns = campaigns  # law -> CampaignResult (missing: not started)
        self.reference = reference
        self.meta = meta
        self.interrupted = any(c.interrupted for c in campaigns.values()) or \
            len(campaigns) < len(laws)

    @property
    def rows(self):
        return [{"law": law, **row} for law in self.laws if law in self.campaigns
                for row in self.campaigns[law].rows]

    def summary(self):
        """compare.json."""
        per_law = {}
        for law, res in self.campaigns.items():
            agg = aggregate(res.rows, self.meta["runs"], {})
            agg["time_to_stop_s"] = percentiles(  # believed inside: arrived or stopped-short
                r["t_final"] for r in res.rows if r.get("status") in STOPPED)
            if res.scenario is not None:
                agg["gains"] = law_gains(res.scenario)
            per_law[law] = agg
        paired = {}
        if self.reference in self.campaigns:
            ref_rows = self.campaigns[self.reference].rows
            for law, res in self.campaigns.items():
                if law != self.reference:
                    paired[law] = paired_stats(ref_rows, res.rows)
        return {**self.meta, "laws": self.laws, "reference": self.reference,
                "interrupted": self.interrupted, "per_law": per_law,
                "paired_vs_reference": paired}


COMPARE_PATTERNS = ("compare.csv", "compare.json", "compare.png", "report.html",
                    "campaigns/*/")


def law_gains(sc):
    """Every gain a law flies with, designed or given: the paper's k1, K2, K3 (and k_obs
    with the observer); a baseline's [baseline] values (baselines.gains_used)."""
    if sc.law == "batista2009":
        out = {"k1": float(sc.gains.k1), "K2": np.asarray(sc.gains.K2).tolist(),
               "K3": np.asarray(sc.gains.K3).tolist(),
               "desired_speed_mps": float(sc.gains.desired_speed)}
        if sc.current_mode == "observer":
            out["k_obs"] = float(sc.k_obs)
        return out
    return gains_used(sc.baseline)


def run_compare(scenario, laws, runs, seed=0, workers=None, scheduler=None, sample=10,
                out_dir=None, resume=False, progress=True, chunk_size=None, base_dir=None):
    """One campaign per law, in order, on the same seeds. ``out_dir``: each campaign streams
    into ``out_dir/campaigns/LAW`` (``resume`` continues them); the directory is checked
    before anything runs (outdir: a directory holding files this package did not write is
    refused). A Ctrl-C stops the campaign in flight (its finished rows are kept) and starts
    no further law. Returns a CompareResult; the reference of the paired tests is
    batista2009 if compared, else the first law. ``base_dir``: what a dict scenario's
    relative file names (vehicle.file) are relative to (a scenario file's: its own
    directory)."""
    from .campaign import estimated_bytes, scenario_input
    from ..io.outdir import check_place, start_dir
    from ..scenario import load_scenario

    laws = parse_laws(",".join(laws)) if not isinstance(laws, str) else parse_laws(laws)
    _require_scipy()
    inp = scenario_input(scenario, base_dir)
    source = inp.source
    sources = {law: law_source(source, law) for law in laws}
    sc = None
    for law in laws:  # every law's scenario valid before anything runs
        sc = load_scenario(type(inp)(sources[law], inp.base_dir).resolved())
    if out_dir is not None:
        need = len(laws) * estimated_bytes(sc, runs, None)
        out = check_place(out_dir, need_bytes=need, what="a comparison", sibling=False,
                          kind="compare")
        if resume and not (out / "campaigns").is_dir():
            raise ScenarioError(f"--resume: {out} holds no comparison to resume (no "
                                "campaigns/)")
        start_dir(out, "compare", COMPARE_PATTERNS)
    campaigns = {}
    for law in laws:
        law_dir = None if out_dir is None else Path(out_dir) / "campaigns" / law
        if law_dir is not None:
            law_dir.parent.mkdir(parents=True, exist_ok=True)
        if progress:  # the label of the progress bar below it, on stderr with the bar
            print(f"usbl-homing: compare: law {law}", file=sys.stderr, flush=True)
        res = run_campaign(sources[law], runs, seed=seed, workers=workers, scheduler=scheduler,
                           sample=sample, progress=progress, out_dir=law_dir,
                           resume=resume and law_dir is not None and law_dir.exists(),
                           chunk_size=chunk_size, base_dir=inp.base_dir)
        if law_dir is not None:
            write_campaign(law_dir, res, plots=False)
        campaigns[law] = res
        if res.interrupted:
            break
    reference = REFERENCE if REFERENCE in laws else laws[0]
    meta = {"scenario": source.get("name", "scenario"), "seed": seed, "runs": runs}
    return CompareResult(laws, campaigns, reference, meta)


def write_compare(out_dir, result, plots=True):
    """compare.csv, compare.json, compare.png and report.html in ``out_dir``, each written
    through a temporary file and renamed (a file there that this package did not write is
    refused, never replaced); returns compare.json's dict."""
    from ..io.outdir import check_place, staged_files, start_dir
    from ..io.output import write_csv_table, write_json

    out = check_place(out_dir, what="a comparison", sibling=False, kind="compare")
    start_dir(out, "compare", COMPARE_PATTERNS)
    summary = result.summary()
    with staged_files(out, "compare") as tmp:
        write_csv_table(tmp / "compare.csv", result.rows)
        write_json(tmp / "compare.json", summary)
        figures = {}
        if plots and result.rows:
            fig = compare_figure(result, summary)
            fig.savefig(tmp / "compare.png", dpi=110)
            import matplotlib.pyplot as plt

            plt.close(fig)
            figures["compare"] = tmp / "compare.png"
        write_compare_report(tmp, result, summary, figures)
    return summary


def write_compare_report(out, result, summary, figures):
    """report.html: the settings, one row per law (arrivals with their Wilson interval,
    status counts, medians), the paired tests, the figure and the sortable runs."""
    from ..io.report import write_report

    per_law = []
    statuses = list(dict.fromkeys(s for agg in summary["per_law"].values()
                                  for s, v in agg["status_counts"].items() if v))
    for law, agg in summary["per_law"].items():
        lo, hi = agg["success_rate_ci95"]
        med = {k: (agg[k] or {}).get("p50") for k in ("time_to_reach_s", "miss_m",
                                                      "path_length_m", "saturation_time_s")}
        per_law.append({"law": law, "runs": agg["runs_done"], "arrived": agg["arrived"],
                        "arrival rate": agg["success_rate"], "95 % CI low": lo,
                        "95 % CI high": hi,  # every law a cell per status seen, 0 too
                        **{f"{k} (count)": agg["status_counts"].get(k, 0) for k in statuses},
                        **{f"median {k}": v for k, v in med.items()}})
    paired = [{"law": law, **{f"{k}.{sub}" if isinstance(v, dict) else k: x
                              for k, v in stats.items()
                              for sub, x in (v.items() if isinstance(v, dict) else [(k, v)])}}
              for law, stats in summary["paired_vs_reference"].items()]
    settings = {"comparison": {"laws": ", ".join(result.laws), "runs per law":
                               summary["runs"], "seed": summary["seed"],
                               "reference": summary["reference"]}}
    gains = [{"law": law, "gain": key, "value": json.dumps(v) if isinstance(v, list) else v}
             for law, agg in summary["per_law"].items()
             for key, v in (agg.get("gains") or {}).items()]
    write_report(out, f"{summary['scenario']}: comparison of laws", settings,
                 {"Per law (arrivals judged on the true range)": per_law,
                  f"Paired against {summary['reference']}": paired,
                  "Gains used (designed or given; SI units, degrees where the key says so)":
                      gains}, figures, result.rows)


def _fmt(x, spec):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return format("-", ">" + spec.split(".")[0])
    return format(x, spec)


def table_text(summary):
    """The table printed at the end of ``usbl-homing compare``: per law, the verdicts, medians
    (t_reach of arrived runs, t_stop of runs that believed they were inside, miss distance of
    stopped-short runs, path, time at a limit) and the paired tests against the reference
    (McNemar p; median paired difference and Wilcoxon p of t_reach and of t_stop)."""
    ref = summary["reference"]
    cols = [("law", 13), ("arrived", 9), ("rate", 6), ("95 % CI", 11), ("short", 5),
            ("t-out", 5), ("div", 4), ("t_reach", 8), ("t_stop", 7), ("miss", 6),
            ("path", 6), ("sat", 6), ("McNemar", 8), ("dt_reach", 8), ("p", 7),
            ("dt_stop", 8), ("p", 7)]
    lines = [f"{summary['scenario']}: {summary['runs']} paired runs per law, seed "
             f"{summary['seed']}; medians in s and m; paired tests against {ref}",
             " ".join(format(name, f"<{w}" if k == 0 else f">{w}")
                      for k, (name, w) in enumerate(cols))]
    med = lambda d: None if d is None else d["p50"]  # noqa: E731
    for law, agg in summary["per_law"].items():
        lo, hi = agg["success_rate_ci95"]
        p = summary["paired_vs_reference"].get(law)
        counts = agg["status_counts"]
        wr = p and p["wilcoxon_time_to_reach"]
        ws = p and p["wilcoxon_time_to_stop"]
        cells = [f"{law:<13s}", f"{agg['arrived']:>4d}/{agg['runs_done']:<4d}",
                 _fmt(agg["success_rate"], "6.3f"), f"{lo:5.3f}-{hi:5.3f}",
                 f"{counts['stopped-short']:5d}", f"{counts['timeout']:5d}",
                 f"{counts['diverged']:4d}", _fmt(med(agg["time_to_reach_s"]), "8.1f"),
                 _fmt(med(agg["time_to_stop_s"]), "7.1f"), _fmt(med(agg["miss_m"]), "6.2f"),
                 _fmt(med(agg["path_length_m"]), "6.0f"),
                 _fmt(med(agg["saturation_time_s"]), "6.1f"),
                 _fmt(p and p["mcnemar"]["p_value"], "8.3g"),
                 _fmt(wr and wr["median_difference_s"], "8.1f"), _fmt(wr and wr["p_value"], "7.2g"),
                 _fmt(ws and ws["median_difference_s"], "8.1f"), _fmt(ws and ws["p_value"], "7.2g")]
        lines.append(" ".join(cells))
    return "\n".join(lines)


# ---------------------------------------------------------------- the figure

def compare_figure(result, summary):
    """The metrics side by side per law, and overlaid sample trajectories (top and side)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    laws = [law for law in result.laws if law in result.campaigns]
    colors = {law: f"C{i}" for i, law in enumerate(LAWS)}
    fig, axes = plt.subplots(2, 4, figsize=(17, 8))
    ax = axes[0, 0]
    for i, law in enumerate(laws):
        agg = summary["per_law"][law]
        rate = agg["success_rate"] or 0.0
        lo, hi = agg["success_rate_ci95"]
        ax.bar(i, rate, color=colors[law])
        ax.errorbar(i, rate, yerr=[[rate - lo], [hi - rate]], color="k", capsize=4)
    ax.set_xticks(range(len(laws)), laws, rotation=20)
    ax.set_ylim(0, 1.05)
    ax.set_title("arrived (true range), 95 % Wilson CI")

    def box(ax, key, title, rows_filter=None, log=False, shift=0.0, width=0.5, hatch=None):
        data = []
        for law in laws:
            rows = [r for r in result.campaigns[law].rows if r.get("status") not in JUDGED_OUT]
            if rows_filter:
                rows = [r for r in rows if rows_filter(r)]
            data.append([r[key] for r in rows if r.get(key) is not None])
        parts = ax.boxplot([d if d else [np.nan] for d in data], patch_artist=True,
                           positions=np.arange(1, len(laws) + 1) + shift, widths=width,
                           showfliers=True, flierprops={"markersize": 2}, manage_ticks=False)
        for patch, law in zip(parts["boxes"], laws):
            patch.set_facecolor(colors[law])
            patch.set_alpha(0.6)
            if hatch:
                patch.set_hatch(hatch)
        ax.set_xticks(range(1, len(laws) + 1), laws, rotation=20)
        if log:
            ax.set_yscale("log")
        ax.set_title(title)

    box(axes[0, 1], "time_to_reach_s", "", lambda r: r["status"] == "arrived", shift=-0.18,
        width=0.32)
    box(axes[0, 1], "t_final", "time (s): to reach (arrived), to stop (hatched: arrived\n"
        "or stopped-short, believed inside)", lambda r: r["status"] in STOPPED, shift=0.18,
        width=0.32, hatch="///")
    box(axes[0, 2], "final_true_range_m", "final true range (m)", log=True)
    box(axes[0, 3], "path_length_m", "path length (m)")
    box(axes[1, 0], "saturation_time_s.any", "time at an actuator limit (s)")
    ax = axes[1, 1]
    width = 0.8 / max(1, len(laws))
    ref = result.reference if result.reference in laws else laws[0]
    ref_rows = [r for r in result.campaigns[ref].rows if r.get("status") not in JUDGED_OUT]
    for i, law in enumerate(laws):
        rows = [r for r in result.campaigns[law].rows if r.get("status") not in JUDGED_OUT]
        rel = []
        for c in CHANNELS:
            base = np.median([r[f"control_effort.{c}"] for r in ref_rows]) if ref_rows else 1.0
            val = np.median([r[f"control_effort.{c}"] for r in rows]) if rows else np.nan
            rel.append(val / base if base > 0 else np.nan)
        ax.bar(np.arange(4) + i * width, rel, width, color=colors[law], label=law)
    ax.set_xticks(np.arange(4) + 0.4 - width / 2, ["∫τ_u²", "∫τ_p²", "∫τ_q²", "∫τ_r²"])
    ax.set_yscale("log")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_title(f"median control effort / {ref}'s")
    top, side = axes[1, 2], axes[1, 3]
    sc = result.campaigns[laws[0]].scenario
    target = None
    if sc is not None and not any(k.startswith("target") for k in sc.random):
        target = np.asarray(sc.target_ned, float)
    # The view: the box around the starts and the transponder, padded by a quarter of its
    # size; a path that leaves it (an overshoot, a run that drifts off) is cut and counted.
    paths = []
    for law in laws:
        res = result.campaigns[law]
        for k, pos in sorted(res.positions.items()):
            horiz = np.hypot(pos[:, 1] - pos[0, 1], pos[:, 2] - pos[0, 2])
            kw = {"color": colors[law], "lw": 0.8, "alpha": 0.7}
            top.plot(pos[:, 2], pos[:, 1], **kw)
            side.plot(horiz, pos[:, 3], **kw)
            paths.append((pos, horiz, target if target is not None else pos[-1, 1:4]))
    if paths:
        frame = np.vstack([np.r_[pos[0, 2], pos[0, 1], 0.0, pos[0, 3]] for pos, _, _ in paths]
                          + [np.r_[tg[1], tg[0], np.hypot(*(tg[:2] - pos[0, 1:3])), tg[2]]
                             for pos, _, tg in paths])
        lo, hi = frame.min(axis=0), frame.max(axis=0)
        pad = 0.25 * (hi - lo) + 1.0
        lo, hi = lo - pad, hi + pad
        pts = [np.column_stack([pos[:, 2], pos[:, 1], horiz, pos[:, 3]])
               for pos, horiz, _ in paths]
        out = sum(1 for q in pts if np.any((q < lo) | (q > hi)))
        top.set_xlim(lo[0], hi[0])
        top.set_ylim(lo[1], hi[1])
        side.set_xlim(lo[2], hi[2])
        side.set_ylim(hi[3], lo[3])  # depth down
        if out:
            for a in (top, side):
                a.text(0.98, 0.02, f"{out} of {len(pts)} paths leave the view (cut)",
                       transform=a.transAxes, ha="right", va="bottom", fontsize=8,
                       color="tab:gray", bbox=dict(fc="white", ec="none", alpha=0.8))
    else:
        side.invert_yaxis()
    if target is not None:
        top.plot(target[1], target[0], "k*", ms=12)
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.set_title("sample trajectories, top view (star: transponder)")
    side.set_xlabel("horizontal distance from the start (m)")
    side.set_ylabel("depth (m)")
    side.set_title("sample trajectories, side view")
    fig.suptitle(f"{summary['scenario']}: {summary['runs']} paired runs per law "
                 f"(seed {summary['seed']})")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    # one legend of the laws' colours, below the panels: over no data
    fig.legend(handles=[plt.Rectangle((0, 0), 1, 1, color=colors[law], alpha=0.8, label=law)
                        for law in laws], loc="lower center", ncol=len(laws), fontsize=9,
               frameon=False)
    return fig
