"""Command-line entry point: ``usbl-homing scenarios | show NAME | run NAME|FILE | ...``.

Nothing heavy is imported here: numpy, numba (and matplotlib, scipy, dask below them) load
inside the commands that need them, so that ``usbl-homing --version``, ``scenarios``,
``vehicles`` and ``show`` start in a fraction of a second (docs/outputs.md, "Scripting")."""

import argparse
import re
import sys
from contextlib import contextmanager

from .io.interop import commands as _interop


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (``usbl-homing: error: ...``, exit 2), not the
    usage block; a value the user typed is echoed to at most 80 characters."""

    def error(self, message):
        message = re.sub(r"'([^']{80})[^']+'", r"'\1...'", " ".join(message.split()))
        sub = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f"{sub}: " if sub else ""
        hint = f"usbl-homing {sub} --help" if sub else "usbl-homing --help"
        self.exit(2, f"usbl-homing: error: {where}{message} (see {hint})\n")


def _parser():
    p = _Parser(
        prog="usbl-homing",
        description="Sensor-based USBL homing of an underactuated AUV (Batista, Silvestre and "
                    "Oliveira, IEEE T-RO 2009).")
    p.add_argument("--version", action=_VersionAction)
    p.add_argument("-q", "--quiet", action="store_true",
                   help="print nothing but errors (no result line, no progress bar)")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("scenarios", help="list the scenario presets")
    sub.add_parser("vehicles", help="list the vehicle presets (size, mass, source)")
    show = sub.add_parser("show", help="print a scenario or vehicle preset's TOML, to copy "
                                       "and edit")
    show.add_argument("name")
    run = sub.add_parser("run", help="run a preset or a scenario file")
    run.add_argument("scenario", help="a preset name (see 'scenarios') or a path to a .toml file")
    run.add_argument("--out", required=True, help="output directory")
    run.add_argument("--no-plots", action="store_true", help="skip the figures")
    run.add_argument("--log-format", choices=("csv", "npz"), default="csv",
                     help="run.csv (text, 17 digits) or run.npz (binary, exact, faster)")
    run.add_argument("--seed", type=_seed, default=0,
                     help="seed of the run's random generator (noise, drawn parameters; "
                          "default 0)")
    paper = sub.add_parser("paper", help="run every simulation of the paper (paper-1, -2, -3) "
                                         "with its figures")
    paper.add_argument("--out", required=True, help="output directory (one folder per run)")
    camp = sub.add_parser("campaign", help="Monte Carlo: many seeded runs of one scenario")
    camp.add_argument("scenario", help="a preset name or a path to a .toml file")
    camp.add_argument("--runs", type=_positive, required=True, help="number of runs")
    camp.add_argument("--seed", type=_seed, default=0, help="campaign seed (default 0)")
    camp.add_argument("--workers", type=_positive, default=None,
                      help="local parallel runs (default: the number of CPUs)")
    camp.add_argument("--scheduler", default=None,
                      help="tcp://HOST:PORT of a Dask scheduler (pip install "
                           "'usbl-homing[cluster]')")
    camp.add_argument("--out", required=True, help="output directory")
    camp.add_argument("--sample", type=_nonnegative, default=20,
                      help="runs whose trajectories are kept for the overlay figure (20)")
    camp.add_argument("--resume", action="store_true",
                      help="continue the campaign in --out, running only its missing runs")
    camp.add_argument("--log-period", type=_seconds, default=None,
                      help="opt-in: keep every run's log, one row per this many seconds, in "
                           "DIR/runs/")
    camp.add_argument("--chunk-size", type=_positive, default=None,
                      help="runs per Dask task (default: automatic)")
    camp.add_argument("--no-plots", action="store_true")
    camp.add_argument("--no-progress", action="store_true", help="no progress bar")
    comp = sub.add_parser("compare", help="the paper's law against baselines, on paired seeds")
    comp.add_argument("scenario", help="a preset name or a path to a .toml file (sampled mode)")
    comp.add_argument("--laws", default="batista2009,pure-pursuit,ilos,alos",
                      help="comma-separated laws (default: all four)")
    comp.add_argument("--runs", type=_positive, required=True, help="runs per law")
    comp.add_argument("--seed", type=_seed, default=0, help="campaign seed (default 0)")
    comp.add_argument("--workers", type=_positive, default=None,
                      help="local parallel runs (default: the number of CPUs)")
    comp.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a Dask scheduler")
    comp.add_argument("--out", required=True, help="output directory")
    comp.add_argument("--sample", type=_nonnegative, default=10,
                      help="runs per law whose trajectories are overlaid (10)")
    comp.add_argument("--resume", action="store_true",
                      help="continue the comparison in --out, running only its missing runs")
    comp.add_argument("--no-plots", action="store_true")
    comp.add_argument("--no-progress", action="store_true", help="no progress bar")
    _interop.add_parsers(sub)
    _add_vehicle_parser(sub)
    for name in ("run", "campaign", "compare", "paper"):
        _add_json_option(sub.choices[name])
    _add_global_options(sub)
    return p


def _add_json_option(parser):
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object on stdout (status, true final range or "
                             "counts, the files written) instead of the result line")


def _add_global_options(sub):
    """The main parser's options accepted after the subcommand too (``run X -q``). SUPPRESS:
    an option not given after the subcommand keeps the value given before it."""
    for parser in sub.choices.values():
        parser.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                            help="print nothing but errors (no result line, no progress bar)")
        parser.add_argument("--version", action=_VersionAction)


class _VersionAction(argparse.Action):
    """--version, looked up only when asked (importing importlib.metadata takes about 0.1 s)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                         nargs=0, help="show the version and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"usbl-homing {_version()}")
        parser.exit()


def _add_vehicle_parser(sub):
    v = sub.add_parser("vehicle", help="estimate a vehicle file (added mass, inertia, damping, "
                                       "fins, limits) from a torpedo hull's length, diameter "
                                       "and mass")
    num = _positive_number
    v.add_argument("--length", type=num, required=True, metavar="L", help="hull length, m")
    v.add_argument("--diameter", type=num, required=True, metavar="D", help="hull diameter, m")
    v.add_argument("--mass", type=num, required=True, metavar="M", help="mass in air, kg")
    v.add_argument("--speed", type=num, default=2.0, metavar="U",
                   help="cruise speed, m/s, where the lift terms are evaluated (default 2, "
                        "the paper's V_d)")
    v.add_argument("--out", required=True, metavar="FILE.toml", help="the vehicle file to write "
                                                                      "(not overwritten)")
    v.add_argument("--name", default=None, help="the vehicle's name (default: the file's stem)")
    v.add_argument("--added-mass", choices=("strip", "spheroid"), default="strip",
                   help="strip: Prestero's strip theory on the Myring hull (default); spheroid: "
                        "Lamb's k-factors of the spheroid of the same length and diameter")
    v.add_argument("--rho", type=num, default=1025.0, help="water density, kg/m^3 (1025)")
    v.add_argument("--nose", type=num, default=None, metavar="M",
                   help="Myring nose length, m (default 1.0 D)")
    v.add_argument("--tail", type=num, default=None, metavar="M",
                   help="Myring tail length, m (default 2.83 D; closes at 25 deg)")
    v.add_argument("--cg-below-cb", type=_nonnegative_number, default=None, metavar="M",
                   help="z_G, the centre of gravity below the centre of buoyancy, m "
                        "(default 0.1 D)")
    v.add_argument("--top-speed", type=num, default=None, metavar="V",
                   help="the speed the thrust limit holds, m/s (default 1.25 U)")
    v.add_argument("--fin-area", type=num, default=None, metavar="S",
                   help="planform area of one plane of fins (its 2 fins), m^2 "
                        "(default 0.0262 L D, REMUS 100 scaled)")
    v.add_argument("--fin-position", type=num, default=None, metavar="X",
                   help="the fins' centre of pressure from the nose, m (default 0.939 L)")
    v.add_argument("--fin-tip-radius", type=num, default=None, metavar="A",
                   help="the fin tips' distance from the axis, m (default 1.37 D/2)")
    v.add_argument("--fin-chord", type=num, default=None, metavar="C",
                   help="fin chord, m (default 0.0556 L)")
    v.add_argument("--fin-aspect-ratio", type=num, default=2.21, metavar="AR",
                   help="effective aspect ratio of the fins (2.21, REMUS 100)")
    v.add_argument("--fin-max-angle", type=num, default=20.0, metavar="DEG",
                   help="fin deflection limit, deg (20)")


def _number(minimum, strict):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        ok = value > minimum if strict else value >= minimum
        if not (ok and value < float("inf")):
            raise argparse.ArgumentTypeError(
                f"must be a finite number {'>' if strict else '>='} {minimum:g}, got {text!r}")
        return value
    return parse


_positive_number = _number(0.0, True)
_nonnegative_number = _number(0.0, False)


def _whole_number(minimum):
    """An argparse type: a whole number >= minimum, refused with a one-line message."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be a whole number >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}, got {value}")
        return value
    return parse


def _seconds(text):
    """An argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (0.0 < value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text!r}")
    return value


_positive = _whole_number(1)
_nonnegative = _seed = _whole_number(0)


def _version():
    from .core.version import package_version

    return package_version()


# ---------------------------------------------------------------- light commands (no numpy)

def _preset_names(folder):
    from importlib import resources

    return sorted(p.name[:-5] for p in (resources.files("usbl_homing") / folder).iterdir()
                  if p.name.endswith(".toml"))


def _preset_file_text(folder, name):
    from importlib import resources

    return (resources.files("usbl_homing") / folder / f"{name}.toml").read_text()


def scenario_presets():
    return _preset_names("scenarios")


def vehicle_presets():
    return _preset_names("vehicles")


class _BadInput(Exception):
    """A one-line error of a light command (exit 2), without importing scenario.py."""


def _cmd_vehicles():
    import tomllib

    for name in vehicle_presets():
        data = tomllib.loads(_preset_file_text("vehicles", name))
        size = f"{data.get('length_m', float('nan')):g} m, {data.get('mass_kg', float('nan')):g} kg"
        cite = data.get("source", {}).get("citation", "")
        print(f"{name:12s} {size:18s} {data.get('description', '')}")
        print(f"{'':12s} source: {cite.split(';')[0][:110]}")


def _cmd_show(name):
    if name in scenario_presets():
        sys.stdout.write(_preset_file_text("scenarios", name))
    elif name in vehicle_presets():
        sys.stdout.write(f"# Vehicle preset {name!r}. To use your own numbers: save this as a file, "
                         "edit it, and point\n# a scenario at it with [vehicle] file = "
                         "\"this-file.toml\" (or keep preset = \"{name}\" and\n# override single "
                         "keys in [vehicle]).\n".replace("{name}", name))
        sys.stdout.write(_preset_file_text("vehicles", name))
    else:
        raise _BadInput(f"{name}: unknown preset; scenarios: {', '.join(scenario_presets())}; "
                        f"vehicles: {', '.join(vehicle_presets())}")


def _cmd_scenarios():
    """Each preset's name and description, read from its TOML (the description is the file's
    own top-level key, as load_scenario reads it)."""
    import tomllib

    for name in scenario_presets():
        data = tomllib.loads(_preset_file_text("scenarios", name))
        print(f"{name:24s} {data.get('description', '')}")


def _cmd_run(args):
    import signal

    from .io.output import check_out_dir, estimated_run_bytes, write_run
    from .engine.runner import StopOnSignals, simulate

    sc = load_scenario(args.scenario)
    log_format = getattr(args, "log_format", "csv")
    # the place before the run, not after it: exists or can be made, writable, room enough
    check_out_dir(args.out, need_bytes=estimated_run_bytes(sc, log_format, not args.no_plots))
    # Ctrl-C or SIGTERM: the run ends at its next slice and the partial run is written; a
    # signal while writing waits for the files to be complete
    with StopOnSignals((signal.SIGINT, signal.SIGTERM)) as stop:
        traj = simulate(sc, seed=args.seed, interruptible=True, stop=stop)
        from .scenario import scenario_record

        summary = write_run(args.out, traj, plots=not args.no_plots, log_format=log_format,
                            record=scenario_record(sc, args.seed, _version()))
    _report_run(args, sc.name, summary, traj.exit_code)
    return traj.exit_code


PAPER = ("paper-1", "paper-2", "paper-3")
# Each simulation's documented outcome (docs/outputs.md, "usbl-homing paper"): paper-1 and
# paper-2 (no noise) arrive; paper-3 (the paper's noise, seed 0) stops on its belief, and with
# the paper's one-fix stop rule that is usually a noisy fix inside R_min before the true
# position is (stopped-short, by design; docs/realism.md).
PAPER_OUTCOMES = {"paper-1": ("arrived",), "paper-2": ("arrived",),
                  "paper-3": ("arrived", "stopped-short")}


def _cmd_paper(args):
    """Each simulation of Section VI into OUT/<name>. Exit 0 when every one ended in its
    documented outcome (PAPER_OUTCOMES), 130 if interrupted, 1 otherwise."""
    import json
    from pathlib import Path

    from .io.output import check_out_dir

    out = Path(args.out)
    for name in PAPER:
        check_out_dir(out / name)
    runs = []
    for name in PAPER:
        sub = argparse.Namespace(scenario=name, out=str(out / name), no_plots=False, seed=0,
                                 quiet=args.quiet or args.json, json=False)
        code = _cmd_run(sub)
        status = json.loads((out / name / "summary.json").read_text())["status"]
        runs.append({"scenario": name, "status": status, "exit_code": code,
                     "documented_outcome": list(PAPER_OUTCOMES[name]),
                     "as_documented": status in PAPER_OUTCOMES[name], "out": str(out / name)})
        if code == 130:
            break
    ok = len(runs) == len(PAPER) and all(r["as_documented"] for r in runs)
    code = 130 if runs[-1]["exit_code"] == 130 else 0 if ok else 1
    if args.json:
        _print_json({"command": "paper", "exit_code": code, "as_documented": ok, "runs": runs,
                     "out": str(out)})
    elif not args.quiet:
        what = ", ".join(f"{r['scenario']} {r['status']}" for r in runs)
        verdict = ("every simulation ended as documented" if ok else
                   "NOT as documented: " + ", ".join(
                       f"{r['scenario']} expected {' or '.join(r['documented_outcome'])}"
                       for r in runs if not r["as_documented"]) if code != 130 else
                   "interrupted")
        print(f"paper: {len(runs)}/{len(PAPER)} simulations run ({what}); {verdict} -> {out}")
    return code


def load_scenario(source, name=None):
    """scenario.load_scenario, imported when a command needs it."""
    from .scenario import load_scenario as load

    return load(source, name)


# ---------------------------------------------------------------- scripting: --json, warnings

def _print_json(obj):
    import json

    print(json.dumps(obj, allow_nan=False, default=_json_default))


def _json_default(x):
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def _files(out):
    """The paths in an output directory after a command wrote it (directories end in /)."""
    from pathlib import Path

    out = Path(out)
    if not out.is_dir():
        return []
    return sorted(str(p) + ("/" if p.is_dir() else "") for p in out.iterdir()
                  if not p.name.startswith("."))


def _finite(x):
    return None if x is None or x != x or x in (float("inf"), float("-inf")) else x


def _report_run(args, name, summary, code):
    """The result of ``run``: one line, or with --json one JSON object."""
    if getattr(args, "json", False):
        keys = ("status", "final_true_range_m", "stop_radius_m", "miss_m", "t_final",
                "time_to_reach_s", "final_range_m", "r_min_m", "seed", "wall_time_s")
        _print_json({"command": "run", "scenario": name, "exit_code": code,
                     **{k: _finite(summary.get(k)) for k in keys},
                     "out": str(args.out), "files": _files(args.out)})
    elif not args.quiet:
        print(run_line(name, summary) + f" -> {args.out}")


@contextmanager
def _one_line_warnings():
    """While the CLI runs, a warning is printed as one line ``usbl-homing: warning: ...``
    (no file name, line number or source line). Only the formatting is replaced (not
    showwarning), so filters and warnings.catch_warnings(record=True) still see every
    warning; restored on exit."""
    import warnings

    def fmt(message, category, filename, lineno, line=None):
        text = " ".join(str(message).split())
        return f"usbl-homing: warning: {text}\n"

    saved = warnings.formatwarning
    warnings.formatwarning = fmt
    try:
        yield
    finally:
        warnings.formatwarning = saved


def run_line(name, s):
    """One line: the verdict and the true final range first, then what the vehicle
    believed, then the bookkeeping."""
    def m(x):
        return "n/a" if x is None else f"{x:.3f} m"

    text = (f"{name}: {s['status']}, true final range {m(s['final_true_range_m'])} (stop radius "
            f"{m(s['stop_radius_m'])}")
    if s["status"] == "stopped-short":
        text += f", missed by {m(s['miss_m'])}"
    text += f"); believed range {m(s['final_range_m'])} at t = {s['t_final']:.2f} s"
    if s["status"] == "diverged":
        text += f" (non-finite state found at t = {s['diverged_at_s']:.2f} s)"
    return text + (f"; R_min {m(s['r_min_m'])}, {s['steps']} steps in "
                   f"{s['wall_time_s']:.2f} s")


def _cmd_campaign(args):
    from .campaigns.campaign import CampaignStopped, run_campaign, write_campaign

    try:
        res = run_campaign(args.scenario, args.runs, seed=args.seed, workers=args.workers,
                           scheduler=args.scheduler, sample=args.sample,
                           log_period=args.log_period, chunk_size=args.chunk_size,
                           progress=not (args.no_progress or args.quiet), out_dir=args.out,
                           resume=args.resume)
    except CampaignStopped as exc:
        print(f"usbl-homing: campaign stopped: {exc} -> {args.out}", file=sys.stderr)
        if getattr(args, "json", False):
            _print_json({"command": "campaign", "exit_code": 1, "state": "stopped",
                         "error": str(exc), "out": str(args.out), "files": _files(args.out)})
        return 1
    write_campaign(args.out, res, plots=not args.no_plots)
    return _report_campaign(args, res)


def _report_campaign(args, res):
    """The result of ``campaign``: one line, or with --json one JSON object; the exit code."""
    agg = res.aggregates
    code = 130 if res.interrupted else 0
    lo, hi = agg["success_rate_ci95"]
    if getattr(args, "json", False):
        _print_json({"command": "campaign", "scenario": agg["scenario"], "exit_code": code,
                     "state": "interrupted" if res.interrupted else "done",
                     "runs_done": agg["runs_done"], "runs_planned": agg["runs_planned"],
                     "status_counts": agg["status_counts"],
                     "arrival_rate": _finite(agg["success_rate"]),
                     "arrival_rate_ci95": [lo, hi], "wall_time_s": res.wall_time_s,
                     "out": str(args.out), "files": _files(args.out)})
        return code
    state = "interrupted, kept" if res.interrupted else "done"
    counts = ", ".join(f"{k} {v}" for k, v in agg["status_counts"].items() if v)
    rate = "n/a" if agg["success_rate"] is None else f"{agg['success_rate']:.3f}"
    if not args.quiet:
        print(f"{agg['scenario']}: {state} {agg['runs_done']}/{agg['runs_planned']} runs: "
              f"{counts}; arrival rate {rate} (95 % CI {lo:.3f}-{hi:.3f}) in "
              f"{res.wall_time_s:.1f} s -> {args.out}")
    return code


def _cmd_compare(args):
    from .campaigns.compare import run_compare, table_text, write_compare

    res = run_compare(args.scenario, args.laws, args.runs, seed=args.seed,
                      workers=args.workers, scheduler=args.scheduler, sample=args.sample,
                      out_dir=args.out, resume=args.resume,
                      progress=not (args.no_progress or args.quiet))
    summary = write_compare(args.out, res, plots=not args.no_plots)
    return _report_compare(args, summary, res.interrupted, table_text)


def _report_compare(args, summary, interrupted, table_text):
    """The result of ``compare``: the table and a closing line, or one JSON object."""
    code = 130 if interrupted else 0
    if getattr(args, "json", False):
        per_law = {law: {"runs_done": a["runs_done"], "arrived": a["arrived"],
                         "status_counts": a["status_counts"],
                         "arrival_rate": _finite(a["success_rate"]),
                         "arrival_rate_ci95": a["success_rate_ci95"]}
                   for law, a in summary["per_law"].items()}
        _print_json({"command": "compare", "scenario": summary["scenario"], "exit_code": code,
                     "state": "interrupted" if interrupted else "done",
                     "runs_per_law": summary["runs"], "seed": summary["seed"],
                     "reference": summary["reference"], "per_law": per_law,
                     "out": str(args.out), "files": _files(args.out)})
        return code
    if args.quiet:
        return code
    print(table_text(summary))
    name = summary["scenario"]
    laws = ", ".join(summary["per_law"])
    if interrupted:
        print(f"{name}: compare interrupted: the finished runs are kept; add --resume to "
              f"continue -> {args.out}")
    else:
        print(f"{name}: compared {laws} on {summary['runs']} paired runs each -> {args.out}")
    return code


# ---------------------------------------------------------------- a vehicle from its hull

def _cmd_vehicle(args):
    """``usbl-homing vehicle``: hull.estimate -> the vehicle file, checked by the loader."""
    import os
    import tempfile
    from pathlib import Path

    from .model import hull

    out = Path(args.out)
    if out.exists():
        raise _BadInput(f"--out: {out} exists; choose a new file (nothing is overwritten)")
    if out.suffix != ".toml":
        raise _BadInput(f"--out: must end in .toml, got {str(out)!r} (e.g. my-auv.toml)")
    L, D = args.length, args.diameter
    if D >= L:
        raise _BadInput(f"--diameter: must be below --length = {L:g} m (a slender hull), got "
                        f"{D:g} m")
    nose = D if args.nose is None else args.nose
    tail = 2.83 * D if args.tail is None else args.tail
    if (args.nose is not None or args.tail is not None) and nose + tail > L:
        raise _BadInput(f"--nose, --tail: together at most --length = {L:g} m, got "
                        f"{nose:g} + {tail:g} m")
    fins = hull.default_fins(L, D)
    fins = hull.Fins(area_m2=args.fin_area or fins.area_m2,
                     x_from_nose_m=args.fin_position or fins.x_from_nose_m,
                     tip_radius_m=args.fin_tip_radius or fins.tip_radius_m,
                     chord_m=args.fin_chord or fins.chord_m,
                     aspect_ratio=args.fin_aspect_ratio, max_angle_deg=args.fin_max_angle)
    if not fins.x_from_nose_m <= L:
        raise _BadInput(f"--fin-position: must be within the hull (<= {L:g} m from the nose), "
                        f"got {fins.x_from_nose_m:g} m")
    if not fins.tip_radius_m > D / 2 * 0.5:
        raise _BadInput(f"--fin-tip-radius: must reach beyond the tail's surface, got "
                        f"{fins.tip_radius_m:g} m (e.g. {1.37 * D / 2:.4g} m)")
    if not 0 < args.fin_max_angle <= 60:
        raise _BadInput(f"--fin-max-angle: must be > 0 and <= 60 deg, got {args.fin_max_angle:g}")
    h = hull.default_hull(L, D, args.nose, args.tail)
    if args.added_mass == "spheroid":
        h = hull.Hull(L, D, h.nose_m, h.tail_m, spheroid=True)
    try:
        est = hull.estimate(L, D, args.mass, speed=args.speed, rho=args.rho, hull=h, fins=fins,
                            added_mass=args.added_mass, cg_below_cb=args.cg_below_cb,
                            top_speed=args.top_speed)
    except ValueError as exc:
        raise _BadInput(str(exc)) from None
    name = args.name or out.stem
    command = " ".join(f"--{k.replace('_', '-')} {getattr(args, k)}" for k in VEHICLE_OPTIONS
                       if getattr(args, k) is not None)
    text = hull.vehicle_toml(est, name=name, command=command)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".toml", dir=out.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        sc = _check_vehicle_file(tmp, args.speed)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    if not args.quiet:
        v = sc.vehicle
        print(f"{name}: vehicle estimated from l = {L:g} m, d = {D:g} m, m = {args.mass:g} kg: "
              f"M = [{', '.join(f'{x:.4g}' for x in v.M.diagonal())}] kg, R_min (14) "
              f"{sc.r_min:.3f} m at V_d = {args.speed:g} m/s -> {out}")
    return 0


class _Terminated(KeyboardInterrupt):
    """SIGTERM outside a command's own handling: unwinds like Ctrl-C, so that every
    temporary is removed on the way out."""


def _on_sigterm(signum, frame):
    raise _Terminated()


VEHICLE_OPTIONS = ("length", "diameter", "mass", "speed", "added_mass", "rho", "nose", "tail",
                   "cg_below_cb", "top_speed", "fin_area", "fin_position", "fin_tip_radius",
                   "fin_chord", "fin_aspect_ratio", "fin_max_angle")


def _check_vehicle_file(path, speed):
    """The written file through the loader and its checks: paper-1 flown by it at V_d =
    ``speed`` (warnings about that scenario are not about the file: not shown)."""
    import tomllib
    import warnings

    from .scenario import preset_text

    data = tomllib.loads(preset_text("paper-1"))
    data["vehicle"] = {"file": str(path)}
    data["controller"]["desired_speed_mps"] = speed
    data["simulation"]["stop_radius_m"] = "r_min"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_scenario(data)


LIGHT_COMMANDS = ("scenarios", "show", "vehicles")


def _dispatch(args):
    if args.command == "scenarios":
        _cmd_scenarios()
        return 0
    if args.command == "show":
        _cmd_show(args.name)
        return 0
    if args.command == "vehicles":
        _cmd_vehicles()
        return 0
    if args.command == "vehicle":
        return _cmd_vehicle(args)
    if args.command == "run":
        return _cmd_run(args)
    if args.command == "campaign":
        return _cmd_campaign(args)
    if args.command == "compare":
        return _cmd_compare(args)
    if args.command == "paper":
        return _cmd_paper(args)
    if args.command in _interop.COMMANDS:
        return _interop.dispatch(args)
    return 2


def _bad_input(exc):
    """Whether ``exc`` is bad input (exit 2): ScenarioError (if scenario.py was loaded at
    all), an OSError, or a light command's _BadInput."""
    scenario = sys.modules.get(f"{__package__}.scenario")
    kinds = (OSError, _BadInput) + ((scenario.ScenarioError,) if scenario else ())
    return isinstance(exc, kinds)


def main(argv=None):
    import signal
    import threading

    args = _parser().parse_args(argv)
    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    with _one_line_warnings():
        try:
            return _dispatch(args)
        except KeyboardInterrupt as exc:
            what = "terminated" if isinstance(exc, _Terminated) else "interrupted"
            print(f"usbl-homing: {what}; nothing half-written is left", file=sys.stderr)
            return 143 if isinstance(exc, _Terminated) else 130
        except Exception as exc:
            if not _bad_input(exc):
                raise
            if isinstance(exc, OSError):
                from .io.outdir import os_error_line

                message = os_error_line(exc)
            else:
                message = str(exc)
            print(f"usbl-homing: error: {message}", file=sys.stderr)
            if getattr(args, "json", False):
                _print_json({"command": args.command, "exit_code": 2, "status": "error",
                             "error": message})
            return 2
        finally:
            if old is not None:
                signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
