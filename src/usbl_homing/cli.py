"""Command-line entry point: ``usbl-homing scenarios | show NAME | run NAME|FILE``."""

import argparse
import re
import sys

from .interop import commands as _interop
from .scenario import (ScenarioError, load_scenario, preset_text, scenario_presets,
                       vehicle_presets, vehicle_text)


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
    p.add_argument("--version", action="version", version=f"usbl-homing {_version()}")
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
    return p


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
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("usbl-homing")
    except PackageNotFoundError:  # run from a source tree
        return "unknown (not installed)"


def _cmd_vehicles():
    import tomllib

    for name in vehicle_presets():
        data = tomllib.loads(vehicle_text(name))
        size = f"{data.get('length_m', float('nan')):g} m, {data.get('mass_kg', float('nan')):g} kg"
        cite = data.get("source", {}).get("citation", "")
        print(f"{name:12s} {size:18s} {data.get('description', '')}")
        print(f"{'':12s} source: {cite.split(';')[0][:110]}")


def _cmd_show(name):
    if name in scenario_presets():
        sys.stdout.write(preset_text(name))
    elif name in vehicle_presets():
        sys.stdout.write(f"# Vehicle preset {name!r}. To use your own numbers: save this as a file, "
                         "edit it, and point\n# a scenario at it with [vehicle] file = "
                         "\"this-file.toml\" (or keep preset = \"{name}\" and\n# override single "
                         "keys in [vehicle]).\n".replace("{name}", name))
        sys.stdout.write(vehicle_text(name))
    else:
        raise ScenarioError(f"{name}: unknown preset; scenarios: {', '.join(scenario_presets())}; "
                            f"vehicles: {', '.join(vehicle_presets())}")


def _cmd_scenarios():
    for name in scenario_presets():
        print(f"{name:24s} {load_scenario(name).description}")


def _cmd_run(args):
    import signal

    from .output import check_out_dir, estimated_run_bytes, write_run
    from .runner import StopOnSignals, simulate

    sc = load_scenario(args.scenario)
    log_format = getattr(args, "log_format", "csv")
    # the place before the run, not after it: exists or can be made, writable, room enough
    check_out_dir(args.out, need_bytes=estimated_run_bytes(sc, log_format, not args.no_plots))
    # Ctrl-C or SIGTERM: the run ends at its next slice and the partial run is written; a
    # signal while writing waits for the files to be complete
    with StopOnSignals((signal.SIGINT, signal.SIGTERM)) as stop:
        traj = simulate(sc, seed=args.seed, interruptible=True, stop=stop)
        summary = write_run(args.out, traj, plots=not args.no_plots, log_format=log_format)
    if not args.quiet:
        print(run_line(sc.name, summary) + f" -> {args.out}")
    return traj.exit_code


PAPER = ("paper-1", "paper-2", "paper-3")


def _cmd_paper(args):
    """Each simulation of Section VI into OUT/<name>; the worst exit code."""
    from pathlib import Path

    from .output import check_out_dir

    out = Path(args.out)
    for name in PAPER:
        check_out_dir(out / name)
    codes = []
    for name in PAPER:
        sub = argparse.Namespace(scenario=name, out=str(out / name), no_plots=False, seed=0,
                                 quiet=args.quiet)
        codes.append(_cmd_run(sub))
        if codes[-1] == 130:
            break
    return max(codes)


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
    from .campaign import CampaignStopped, run_campaign, write_campaign

    try:
        res = run_campaign(args.scenario, args.runs, seed=args.seed, workers=args.workers,
                           scheduler=args.scheduler, sample=args.sample,
                           log_period=args.log_period, chunk_size=args.chunk_size,
                           progress=not (args.no_progress or args.quiet), out_dir=args.out,
                           resume=args.resume)
    except CampaignStopped as exc:
        print(f"usbl-homing: campaign stopped: {exc} -> {args.out}", file=sys.stderr)
        return 1
    write_campaign(args.out, res, plots=not args.no_plots)
    agg = res.aggregates
    lo, hi = agg["success_rate_ci95"]
    state = "interrupted, kept" if res.interrupted else "done"
    counts = ", ".join(f"{k} {v}" for k, v in agg["status_counts"].items() if v)
    rate = "n/a" if agg["success_rate"] is None else f"{agg['success_rate']:.3f}"
    if args.quiet:
        return 130 if res.interrupted else 0
    print(f"{agg['scenario']}: {state} {agg['runs_done']}/{agg['runs_planned']} runs: {counts}; "
          f"arrival rate {rate} (95 % CI {lo:.3f}-{hi:.3f}) in {res.wall_time_s:.1f} s "
          f"-> {args.out}")
    return 130 if res.interrupted else 0


def _cmd_compare(args):
    from .compare import run_compare, table_text, write_compare

    res = run_compare(args.scenario, args.laws, args.runs, seed=args.seed,
                      workers=args.workers, scheduler=args.scheduler, sample=args.sample,
                      out_dir=args.out, resume=args.resume, progress=not args.no_progress)
    summary = write_compare(args.out, res, plots=not args.no_plots)
    print(table_text(summary))
    if res.interrupted:
        print(f"interrupted: the finished runs are kept; add --resume to continue -> "
              f"{args.out}")
        return 130
    print(f"-> {args.out}")
    return 0


class _Terminated(KeyboardInterrupt):
    """SIGTERM outside a command's own handling: unwinds like Ctrl-C, so that every
    temporary is removed on the way out."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def main(argv=None):
    import signal
    import threading

    args = _parser().parse_args(argv)
    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _dispatch(args)
    except ScenarioError as exc:
        print(f"usbl-homing: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        from .outdir import os_error_line

        print(f"usbl-homing: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, _Terminated) else "interrupted"
        print(f"usbl-homing: {what}; nothing half-written is left", file=sys.stderr)
        return 143 if isinstance(exc, _Terminated) else 130
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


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


if __name__ == "__main__":
    sys.exit(main())
