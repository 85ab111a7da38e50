"""Monte Carlo campaigns: N runs of one scenario, each with its own seed spawned from one
campaign seed, run in parallel (local threads over the GIL-free compiled kernel, or chunks on
a Dask cluster), summarised one row per run and aggregated.

Run k of a campaign seeded S uses the seed ``run_seeds(S, N)[k]``; ``simulate(sc, seed)``
(``usbl-homing run SCENARIO --seed <that seed>``) reproduces it bit for bit.
"""

import json
import math
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .runner import simulate
from .scenario import ScenarioError, load_scenario

SAMPLE_PERIOD_S = 1.0  # positions kept for the overlay figure, one every this many seconds


def run_seeds(seed, n):
    """The N run seeds of a campaign: one 64-bit integer from each child of
    SeedSequence(seed).spawn(N)."""
    children = np.random.SeedSequence(seed).spawn(n)
    return [int(c.generate_state(1, np.uint64)[0]) for c in children]


def flatten(summary, drawn):
    """One campaign row: the drawn values and every summary metric, as flat columns."""
    row = {}
    for key, val in drawn.items():
        val = np.atleast_1d(val)
        if val.size == 1:
            row[key] = float(val[0])
        else:
            for i, x in enumerate(val):
                row[f"{key}_{i}"] = float(x)
    for key, val in summary.items():
        if key in ("scenario", "message"):
            continue
        if isinstance(val, dict):
            for sub, x in val.items():
                row[f"{key}.{sub}"] = x
        else:
            row[key] = val
    return row


def run_one(sc, index, seed, keep_positions=False, log_period=None):
    """One run of a campaign: its row, and (optionally) its positions at 1 Hz and its
    decimated log."""
    period = log_period if log_period else SAMPLE_PERIOD_S
    log_every = max(1, int(round(period / sc.dt)))
    if not (keep_positions or log_period):
        log_every = 10 ** 12  # keep only the first and last rows
    traj = simulate(sc, seed=seed, log_every=log_every)
    row = {"run": index, **flatten(traj.summary(), traj.drawn)}
    positions = traj.columns("t", "x", "y", "z") if keep_positions else None
    log = traj if log_period else None
    return row, positions, log


def run_chunk(source, items, keep, log_period):
    """A chunk of runs ``items = [(index, seed), ...]`` of the scenario ``source`` (a parsed
    TOML dict, so that it travels to other processes); for Dask workers."""
    sc = load_scenario(source)
    out = []
    for index, seed in items:
        row, pos, traj = run_one(sc, index, seed, keep_positions=index in keep,
                                 log_period=log_period)
        log = None
        if traj is not None:
            log = traj.data
        out.append((row, pos, log))
    return out


def success_interval(k, n, z=1.959963984540054):
    """Wilson score interval for a success rate k/n (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends, free of rounding
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


PERCENTILES = (5, 25, 50, 75, 95)


def aggregate(rows, n_planned, meta):
    """campaign.json: success rate with its 95 % interval, and percentiles of the metrics."""
    n = len(rows)
    k = sum(1 for r in rows if r["reached"])
    lo, hi = success_interval(k, n)

    def pct(values):
        v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=float)
        if v.size == 0:
            return None
        return {f"p{q}": float(np.percentile(v, q)) for q in PERCENTILES} | {
            "mean": float(v.mean()), "n": int(v.size)}

    channels = ("tau_u", "tau_p", "tau_q", "tau_r")
    out = dict(meta)
    out.update({
        "runs_planned": n_planned,
        "runs_done": n,
        "reached": k,
        "success_rate": k / n if n else None,
        "success_rate_ci95": [lo, hi],
        "time_to_reach_s": pct(r["time_to_reach_s"] for r in rows if r["reached"]),
        "final_true_range_m": pct(r["final_true_range_m"] for r in rows),
        "final_range_m": pct(r["final_range_m"] for r in rows),
        "path_length_m": pct(r["path_length_m"] for r in rows),
        "control_effort": {c: pct(r[f"control_effort.{c}"] for r in rows) for c in channels},
    })
    return out


@dataclass
class CampaignResult:
    rows: list
    positions: dict = field(default_factory=dict)  # run index -> (t, x, y, z) at 1 Hz
    interrupted: bool = False
    wall_time_s: float = 0.0
    aggregates: dict = None
    logs: dict = field(default_factory=dict)  # run index -> decimated log (opt-in)
    scenario: object = None  # the validated Scenario (for figures and the report)
    source: dict = None  # the scenario as parsed TOML (shown in report.html)


class _Progress:
    """A tqdm bar: runs done, success so far, time left."""

    def __init__(self, total, enabled):
        self.bar = None
        self.ok = 0
        self.n = 0
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="run", dynamic_ncols=True, smoothing=0.05)

    def update(self, row):
        self.n += 1
        self.ok += bool(row["reached"])
        if self.bar is not None:
            self.bar.set_postfix_str(f"reached {self.ok}/{self.n}", refresh=False)
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_campaign(scenario, runs, seed=0, workers=None, scheduler=None, sample=20,
                 log_period=None, chunk_size=None, progress=True, on_row=None,
                 client=None):
    """Run a campaign; returns a CampaignResult (rows sorted by run index).

    ``scenario``: preset name, file path or parsed dict. ``workers``: local threads (default:
    the CPU count). ``scheduler``: address of a Dask scheduler (``tcp://HOST:PORT``), or
    ``client``: a ``distributed.Client``. ``sample``: how many runs keep their positions for
    the overlay figure. ``log_period``: keep every run's log decimated to this period (s).
    ``on_row(row)`` is called as each run finishes. Ctrl-C (KeyboardInterrupt) stops the
    campaign and returns what has finished, with ``interrupted`` set.
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ScenarioError(f"--runs: must be a whole number >= 1, got {runs!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"--seed: must be a whole number >= 0, got {seed!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ScenarioError(f"--workers: must be a whole number >= 1, got {workers!r}")
    source = _source_dict(scenario)
    sc = load_scenario(source)  # validate before starting anything
    seeds = run_seeds(seed, runs)
    keep = set(range(min(sample, runs)))
    items = list(enumerate(seeds))
    result = CampaignResult(rows=[], scenario=sc, source=source)
    bar = _Progress(runs, progress)
    logs = {}
    start = time.perf_counter()

    def take(row, pos, log):
        result.rows.append(row)
        if pos is not None:
            result.positions[row["run"]] = pos
        if log is not None:
            logs[row["run"]] = log
        bar.update(row)
        if on_row is not None:
            on_row(row)

    try:
        with _StopOnSigint() as stop:
            if scheduler is not None or client is not None:
                _run_dask(source, items, keep, log_period, chunk_size, scheduler, client, take,
                          stop)
            else:
                _run_local(sc, items, keep, log_period, workers, take, stop)
            result.interrupted = stop.is_set()
    except KeyboardInterrupt:
        result.interrupted = True
    finally:
        bar.close()
    result.wall_time_s = time.perf_counter() - start
    result.rows.sort(key=lambda r: r["run"])
    result.logs = logs
    meta = {"scenario": sc.name, "seed": seed, "interrupted": result.interrupted,
            "wall_time_s": result.wall_time_s,
            "backend": "dask" if (scheduler or client) else "local"}
    result.aggregates = aggregate(result.rows, runs, meta)
    return result


class _StopOnSigint:
    """While a campaign runs in the main thread, Ctrl-C (SIGINT) only asks it to stop: the
    loops check ``is_set()`` between runs, so no KeyboardInterrupt lands inside a lock of the
    executor. A second Ctrl-C raises KeyboardInterrupt as usual."""

    def __init__(self):
        self._event = threading.Event()
        self._old = None

    def _handler(self, signum, frame):
        if self._event.is_set():
            raise KeyboardInterrupt
        self._event.set()

    def is_set(self):
        return self._event.is_set()

    def set(self):
        self._event.set()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def _source_dict(scenario):
    if isinstance(scenario, dict):
        return scenario
    import tomllib

    from .scenario import preset_text, scenario_presets

    path = Path(str(scenario))
    if isinstance(scenario, str) and scenario in scenario_presets() and not path.exists():
        text = preset_text(scenario)
    elif path.is_file():
        text = path.read_text()
    else:
        raise ScenarioError(f"{scenario}: no such scenario file or preset (presets: "
                            f"{', '.join(scenario_presets())})")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{scenario}: TOML syntax error: {exc}") from None
    data.setdefault("name", path.stem if path.is_file() else str(scenario))
    return data


def _run_local(sc, items, keep, log_period, workers, take, stop):
    """Threads: the compiled kernel releases the GIL, so W threads run W runs at once."""
    import os

    workers = workers or os.cpu_count() or 1
    # Compile (or load the cache) once, before the threads start.
    for index, seed in items[:1]:
        take(*_local(sc, index, seed, keep, log_period))
    rest = iter(items[1:])
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = set()

        def submit_next():
            nxt = None if stop.is_set() else next(rest, None)
            if nxt is not None:
                pending.add(pool.submit(_local, sc, nxt[0], nxt[1], keep, log_period))

        for _ in range(2 * workers):
            submit_next()
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for fut in done:
                    take(*fut.result())
                    submit_next()
                if stop.is_set():
                    break
        except KeyboardInterrupt:  # raised by on_row: stop as Ctrl-C does
            stop.set()
        # Stopping: drop what has not started, keep the runs already inside the kernel.
        for fut in pending:
            fut.cancel()
        for fut in pending:
            if not fut.cancelled():
                take(*fut.result())


def _local(sc, index, seed, keep, log_period):
    row, pos, traj = run_one(sc, index, seed, keep_positions=index in keep,
                             log_period=log_period)
    return row, pos, (traj.data if traj is not None else None)


def _run_dask(source, items, keep, log_period, chunk_size, scheduler, client, take, stop):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ScenarioError("--scheduler: needs the cluster extra: pip install "
                            "'usbl-homing[cluster]'") from None
    own = client is None
    if own:
        if not isinstance(scheduler, str) or not scheduler.startswith("tcp://") or \
                ":" not in scheduler[6:]:
            raise ScenarioError(f"--scheduler: must be tcp://HOST:PORT, got {scheduler!r}")
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ScenarioError(f"--scheduler: cannot reach {scheduler}: {exc}") from None
    try:
        n_workers = max(1, sum(w.get("nthreads", 1) for w in
                               client.scheduler_info().get("workers", {}).values()))
        size = chunk_size or max(1, min(50, len(items) // (4 * n_workers) or 1))
        chunks = [items[i:i + size] for i in range(0, len(items), size)]
        futures = client.map(run_chunk, [source] * len(chunks), chunks,
                             [keep] * len(chunks), [log_period] * len(chunks), pure=False)
        try:
            for fut in as_completed(futures):
                for row, pos, log in fut.result():
                    take(row, pos, log)
                if stop.is_set():
                    break
        except KeyboardInterrupt:  # raised by on_row: stop as Ctrl-C does
            stop.set()
        if stop.is_set():
            client.cancel(futures)
    finally:
        if own:
            client.close()


# ---------------------------------------------------------------- files

def write_campaign(out_dir, result, plots=True):
    """campaign.csv, campaign.json, figures, report.html (and runs/run-K.csv when logs were
    kept)."""
    from .output import write_csv_table

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv_table(out / "campaign.csv", result.rows)
    (out / "campaign.json").write_text(json.dumps(result.aggregates, indent=2) + "\n")
    if getattr(result, "logs", None):
        from .simulation import COLUMNS

        (out / "runs").mkdir(exist_ok=True)
        for k, data in sorted(result.logs.items()):
            np.savetxt(out / "runs" / f"run-{k}.csv", data, delimiter=",", fmt="%.17g",
                       header=",".join(COLUMNS), comments="")
    figures = {}
    if plots and result.rows:
        from . import plots as plotting

        for name, fig in plotting.campaign_figures(result).items():
            figures[name] = out / f"{name}.png"
            fig.savefig(figures[name], dpi=110)
            plotting.close(fig)
    from .report import write_campaign_report

    write_campaign_report(out, result, figures)
