"""The ``export`` and ``replay`` subcommands (added to the CLI by ``add_parsers``)."""

from pathlib import Path

COMMANDS = ("export", "replay")


def add_parsers(sub):
    ex = sub.add_parser("export", help="write a run (or a campaign's logged runs) as a ROS 2 "
                                       "bag (pip install 'usbl-homing[ros]')")
    ex.add_argument("run_dir", metavar="RUN_DIR", help="a run's --out directory, or a "
                                                       "campaign's (with --log-period logs)")
    ex.add_argument("--format", required=True, choices=["rosbag2"],
                    help="rosbag2: a ROS 2 bag directory with MCAP storage")
    ex.add_argument("--out", required=True, metavar="BAG", help="the bag directory to create")
    ex.add_argument("--scenario", default=None,
                    help="the run's scenario, when it is not a preset (for the transponder)")
    rp = sub.add_parser("replay", help="the law on recorded sensor topics of a ROS 2 bag")
    rp.add_argument("bag", metavar="BAG", help="a rosbag2 directory (MCAP or SQLite storage)")
    rp.add_argument("--topics", required=True, metavar="FILE.toml",
                    help="which topic and type each input is (see docs/interop.md)")
    rp.add_argument("--scenario", required=True,
                    help="preset or TOML: gains, vehicle, array mount, control period")
    rp.add_argument("--out", required=True, metavar="DIR",
                    help="writes DIR/replay.csv, DIR/replay.json and DIR/replay_bag")


def _bag_errors():
    try:
        from rosbags.rosbag2 import ReaderError, WriterError
        from rosbags.serde import SerdeError
    except ImportError:
        return ()
    return (ReaderError, WriterError, SerdeError)


def dispatch(args):
    """Run ``args.command`` (one of COMMANDS); bad input is a ScenarioError (exit 2)."""
    from ...scenario import ScenarioError  # here, not at import: `usbl-homing --version` stays fast

    try:
        errors = _bag_errors()
        if args.command == "export":
            return _export(args)
        return _replay(args)
    except ImportError as exc:
        raise ScenarioError(str(exc)) from None
    except errors as exc:
        raise ScenarioError(f"BAG: {exc}") from None


def _size_of(path):
    """Bytes under ``path`` (a file or a directory)."""
    p = Path(path)
    if p.is_file():
        return p.stat().st_size
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


def _export(args):
    from .rosbag import export_rosbag2

    n = export_rosbag2(args.run_dir, args.out, scenario=args.scenario)
    if not getattr(args, "quiet", False):
        print(f"exported {args.run_dir}: {n} messages -> {args.out} (rosbag2, MCAP)")
    return 0


def _replay(args):
    from ...scenario import ScenarioError, load_scenario
    from .replay import read_topics, replay, write_replay

    from ..outdir import check_place

    if not Path(args.bag).exists():
        raise ScenarioError(f"BAG: {args.bag} does not exist")
    topics = read_topics(args.topics)
    sc = load_scenario(args.scenario)
    # the place before the replay: its files take about what the recorded bag does
    check_place(args.out, need_bytes=2 * _size_of(args.bag), what="a replay", kind="replay")
    rows, summary = replay(args.bag, topics, sc)
    write_replay(args.out, rows, summary)
    arrival = summary["arrival_decided_at_s"]
    decided = (f"the law would have decided arrival at t = {arrival:.2f} s" if arrival is not None
               else "the law would not have decided arrival")
    gaps = ", ".join(f"{k} {n}" for kind in ("missing", "stale")
                     for k, n in summary[kind].items())
    if getattr(args, "quiet", False):
        return 0
    print(f"replayed {args.bag}: {summary['commanded']}/{summary['instants']} control instants "
          f"commanded, {summary['fixes_used']} fixes used"
          f"{'; missing/stale: ' + gaps if gaps else ''}; {decided} -> {args.out}")
    return 0
