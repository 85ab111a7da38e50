"""Monte Carlo campaigns: N runs of one scenario, each with its own seed spawned from one
campaign seed, run in parallel (local threads over the GIL-free compiled kernel, or chunks on
a Dask cluster), summarised one row per run and aggregated.

Run k of a campaign seeded S uses the seed ``run_seed(S, k)`` (= ``run_seeds(S, N)[k]``);
``simulate(sc, seed)`` (``usbl-homing run SCENARIO --seed <that seed>``) reproduces it bit for
bit.

Durable: with an output directory, the settings are written first, then each row is appended
to campaign.csv (flushed) as its run finishes, so a kill loses at most the runs in flight;
``resume`` runs only the missing runs. campaign.json and the figures are written at the end
and on Ctrl-C or SIGTERM.
"""

import csv
import json
import math
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .runner import StopOnSignals, prepare_run, run_prepared
from .scenario import ScenarioError, load_scenario

SAMPLE_PERIOD_S = 1.0  # positions kept for the overlay figure, one every this many seconds


def run_seed(seed, k):
    """Run k's seed: one 64-bit integer from the k-th child of SeedSequence(seed), made
    alone (spawn(N)[k] is SeedSequence(seed, spawn_key=(k,)))."""
    child = np.random.SeedSequence(seed, spawn_key=(k,))
    return int(child.generate_state(1, np.uint64)[0])


def run_seeds(seed, n):
    """The N run seeds of a campaign (see ``run_seed``)."""
    return [run_seed(seed, k) for k in range(n)]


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
        if key == "scenario":
            continue
        if isinstance(val, dict):
            for sub, x in val.items():
                row[f"{key}.{sub}"] = x
        else:
            row[key] = val
    return row


def _log_every(sc, keep_positions, log_period):
    period = log_period if log_period else SAMPLE_PERIOD_S
    if not (keep_positions or log_period):
        return 10 ** 12  # keep only the first and last rows
    return max(1, int(round(period / sc.dt)))


def _failed(index, seed, exc):
    """A run that cannot be set up or fails: a row with status "invalid" and its message."""
    text = str(exc) if isinstance(exc, (ScenarioError, ValueError)) else repr(exc)
    return {"run": index, "seed": seed, "status": "invalid", "reached": False,
            "message": text}, None, None


def run_batch(sc, items, keep=(), log_period=None, stop=None):
    """Runs ``items = [(index, seed), ...]`` of a campaign, stepped together (lanes.py):
    for each, its row, and (for the indices in ``keep``) its positions at 1 Hz, and (with
    ``log_period``) its decimated log. A run that cannot be set up or fails is a row with
    status "invalid" and its message, never an exception; the others still run."""
    out = {}
    prepared = []
    shared = None
    for index, seed in items:
        try:
            p = prepare_run(sc, seed, _log_every(sc, index in keep, log_period), shared=shared)
        except Exception as exc:  # noqa: BLE001 - the run's failure is data
            out[index] = _failed(index, seed, exc)
            continue
        shared = shared or p.cfg
        prepared.append((index, p))
    try:
        trajs = run_prepared([p for _, p in prepared], stop=stop)
    except Exception as exc:  # noqa: BLE001
        trajs = [exc] * len(prepared)
    for (index, p), traj in zip(prepared, trajs):
        if isinstance(traj, Exception):
            out[index] = _failed(index, p.seed, traj)
            continue
        row = {"run": index, **flatten(traj.summary(), traj.drawn)}
        positions = traj.columns("t", "x", "y", "z") if index in keep else None
        out[index] = (row, positions, traj if log_period else None)
    return [out[index] for index, _ in items]


def run_chunk(source, items, keep, log_period):
    """A chunk of runs ``items = [(index, seed), ...]`` of the scenario ``source`` (a parsed
    TOML dict, so that it travels to other processes), run as batches; for Dask workers."""
    sc = load_scenario(source)
    out = []
    for row, pos, traj in run_batch(sc, items, keep, log_period):
        out.append((row, pos, None if traj is None else traj.data))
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
STATUSES = ("arrived", "stopped-short", "timeout", "diverged", "interrupted", "invalid")


def percentiles(values):
    """p5 .. p95, mean and count of the finite values (None when there are none)."""
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return None
    return {f"p{q}": float(np.percentile(v, q)) for q in PERCENTILES} | {
        "mean": float(v.mean()), "n": int(v.size)}


def aggregate(rows, n_planned, meta):
    """campaign.json: the success rate (arrivals judged on the true range) with its 95 %
    Wilson interval over the runs that ended (interrupted runs are not counted), counts per
    status, and percentiles of the metrics and of the miss distance."""
    counts = {st: sum(1 for r in rows if r.get("status") == st) for st in STATUSES}
    judged = [r for r in rows if r.get("status") != "interrupted"]
    n = len(judged)
    k = counts["arrived"]
    lo, hi = success_interval(k, n)
    valid = [r for r in judged if r.get("status") != "invalid"]
    channels = ("tau_u", "tau_p", "tau_q", "tau_r")
    out = dict(meta)
    out.update({
        "runs_planned": n_planned,
        "runs_done": n,
        "status_counts": counts,
        "arrived": k,
        "success_rate": k / n if n else None,
        "success_rate_ci95": [lo, hi],
        "time_to_reach_s": percentiles(r["time_to_reach_s"] for r in valid
                                       if r["status"] == "arrived"),
        "miss_m": percentiles(r["miss_m"] for r in valid if r["status"] == "stopped-short"),
        "final_true_range_m": percentiles(r["final_true_range_m"] for r in valid),
        "final_range_m": percentiles(r["final_range_m"] for r in valid),
        "path_length_m": percentiles(r["path_length_m"] for r in valid),
        "control_effort": {c: percentiles(r[f"control_effort.{c}"] for r in valid)
                           for c in channels},
        "saturation_time_s": percentiles(r["saturation_time_s.any"] for r in valid),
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
    scenario: object = None  # the loaded Scenario (for figures and reports)
    source: dict = None  # the scenario as parsed TOML (shown in report.html)


class _Progress:
    """A tqdm bar: runs done, arrivals so far, time left."""

    def __init__(self, total, enabled, initial=0):
        self.bar = None
        self.ok = 0
        self.n = 0
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="run", dynamic_ncols=True,
                            smoothing=0.05)

    def update(self, row):
        self.n += 1
        self.ok += row.get("status") == "arrived"
        if self.bar is not None:
            self.bar.set_postfix_str(f"arrived {self.ok}/{self.n}", refresh=False)
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _whole(name, value, low):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ScenarioError(f"{name}: must be a whole number >= {low}, got {value!r}")
    return int(value)


ROW_BYTES = 1500  # about one campaign.csv row (measured: 1.1-1.4 kB)
SETTINGS = "campaign-settings.json"


def check_campaign_args(runs, seed, workers, sample, log_period, chunk_size, scheduler):
    """Every argument, before anything runs."""
    _whole("--runs", runs, 1)
    _whole("--seed", seed, 0)
    if workers is not None:
        _whole("--workers", workers, 1)
    _whole("--sample", sample, 0)
    if chunk_size is not None:
        _whole("--chunk-size", chunk_size, 1)
    if log_period is not None and (isinstance(log_period, bool) or not isinstance(
            log_period, (int, float)) or not (0 < log_period < math.inf)):
        raise ScenarioError(f"--log-period: must be a finite number of seconds > 0, got "
                            f"{log_period!r}")
    if scheduler is not None:
        parse_scheduler(scheduler)


def parse_scheduler(address):
    """tcp://HOST:PORT with a port in 1-65535, or a clear error."""
    import re

    m = re.fullmatch(r"tcp://([A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\]):(\d{1,5})", str(address))
    if not m or not 1 <= int(m.group(2)) <= 65535:
        raise ScenarioError(f"--scheduler: must be tcp://HOST:PORT (port 1-65535), got "
                            f"{address!r}")
    return address


def estimated_bytes(sc, runs, log_period):
    """What the campaign's files will take: rows, and the decimated logs if asked for."""
    from .simulation import COLUMNS

    size = runs * ROW_BYTES
    if log_period:
        rows = sc.t_max / max(log_period, sc.dt) + 2
        size += runs * rows * len(COLUMNS) * 20  # %.17g text
    return size


def run_campaign(scenario, runs, seed=0, workers=None, scheduler=None, sample=20,
                 log_period=None, chunk_size=None, progress=True, on_row=None,
                 client=None, out_dir=None, resume=False, timeout_s=30.0):
    """Run a campaign; returns a CampaignResult (rows sorted by run index).

    ``scenario``: preset name, file path or parsed dict. ``workers``: local threads (default:
    the CPU count). ``scheduler``: address of a Dask scheduler (``tcp://HOST:PORT``), or
    ``client``: a ``distributed.Client``. ``sample``: how many runs keep their positions for
    the overlay figure. ``log_period``: keep every run's log decimated to this period (s).
    ``on_row(row)`` is called as each run finishes. ``out_dir``: append each row to
    DIR/campaign.csv as it finishes (and write the settings first); ``resume``: continue the
    campaign in ``out_dir``, running only its missing runs. Ctrl-C or SIGTERM stops the
    campaign (no new runs; those in flight finish; a second signal stops them too) and
    returns what has finished, with ``interrupted`` set.
    """
    check_campaign_args(runs, seed, workers, sample, log_period, chunk_size, scheduler)
    source = _source_dict(scenario)
    sc = load_scenario(source)  # validate before starting anything
    settings = {"scenario": source, "seed": seed, "runs": runs, "log_period_s": log_period}
    table = None
    done_rows = []
    if out_dir is not None:
        table, done_rows = _open_table(out_dir, settings, sc, resume, log_period)
    done = {r["run"] for r in done_rows}
    keep = set(range(min(sample, runs)))
    items = ((k, run_seed(seed, k)) for k in range(runs) if k not in done)  # lazily
    result = CampaignResult(rows=list(done_rows), scenario=sc, source=source)
    bar = _Progress(runs, progress, initial=len(done))
    logs = {}
    start = time.perf_counter()

    def take(row, pos, log):
        if table is not None:
            table.append(row)
            if log is not None:
                _write_log(Path(out_dir), row["run"], log)
        result.rows.append(row)
        if pos is not None:
            result.positions[row["run"]] = pos
        if log is not None and table is None:
            logs[row["run"]] = log
        bar.update(row)
        if on_row is not None:
            on_row(row)

    try:
        with StopOnSignals((signal.SIGINT, signal.SIGTERM)) as stop:
            if scheduler is not None or client is not None:
                _run_dask(source, list(items), keep, log_period, chunk_size, scheduler,
                          client, take, stop, timeout_s)
            else:
                _run_local(sc, items, keep, log_period, workers, take, stop,
                           runs - len(done))
            result.interrupted = stop.is_set()
    except KeyboardInterrupt:
        result.interrupted = True
    finally:
        bar.close()
        if table is not None:
            table.close()
    result.wall_time_s = time.perf_counter() - start
    result.rows.sort(key=lambda r: r["run"])
    result.logs = logs
    meta = {"scenario": sc.name, "seed": seed, "interrupted": result.interrupted,
            "wall_time_s": result.wall_time_s, "resumed": bool(done_rows),
            "backend": "dask" if (scheduler or client) else "local"}
    result.aggregates = aggregate(result.rows, runs, meta)
    return result


def _source_dict(scenario):
    if isinstance(scenario, dict):
        return scenario
    import tomllib

    from .scenario import _read_text, parse_toml, preset_text, scenario_presets

    path = Path(str(scenario))
    if isinstance(scenario, str) and scenario in scenario_presets() and not path.exists():
        text = preset_text(scenario)
    elif path.is_file():
        text = _read_text(path, str(scenario))  # UTF-8, at most 50 MB: the loader's reader
    else:
        raise ScenarioError(f"{scenario}: no such scenario file or preset (presets: "
                            f"{', '.join(scenario_presets())})")
    try:
        data = parse_toml(text, str(scenario))  # no RecursionError, 64-bit integers
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{scenario}: TOML syntax error: {exc}") from None
    data.setdefault("name", path.stem if path.is_file() else str(scenario))
    return data


def batch_size(runs, workers):
    """Runs per batch: full blocks of lanes, but at least four batches per worker so the
    threads stay busy to the end."""
    from .lanes import LANES

    return int(max(1, min(LANES, math.ceil(runs / (4 * max(1, workers))))))


def _batches(items, size):
    batch = []
    for item in items:
        batch.append(item)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def _run_local(sc, items, keep, log_period, workers, take, stop, runs):
    """Threads, each stepping a batch of runs at a time: the compiled kernel releases the
    GIL, so W threads run W batches at once."""
    workers = workers or os.cpu_count() or 1
    # Compile (or load the cache) once, before the threads start: one run alone.
    first = None if stop.is_set() else next(items, None)
    if first is not None:
        _take_finished(take, _local(sc, [first], keep, log_period, stop.abort))
    batches = _batches(items, batch_size(runs - 1, workers))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = set()

        def submit_next():
            nxt = None if stop.is_set() else next(batches, None)
            if nxt is not None:
                pending.add(pool.submit(_local, sc, nxt, keep, log_period, stop.abort))

        for _ in range(2 * workers):
            submit_next()
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for fut in done:
                    _take_finished(take, fut.result())
                    submit_next()
                if stop.is_set():
                    break
        except KeyboardInterrupt:  # raised by on_row: stop as Ctrl-C does
            stop.set()
        # Stopping: drop what has not started; the runs already inside the kernel finish
        # (or, after a second signal, end at their next slice and are not kept).
        for fut in pending:
            fut.cancel()
        for fut in pending:
            if not fut.cancelled():
                _take_finished(take, fut.result())


def _take_finished(take, results):
    for result in results:
        if result[0].get("status") != "interrupted":  # an aborted run is not finished
            take(*result)


def _local(sc, batch, keep, log_period, abort=None):
    return [(row, pos, (traj.data if traj is not None else None))
            for row, pos, traj in run_batch(sc, batch, keep, log_period, stop=abort)]


def _connect(Client, scheduler, timeout_s):
    """A Client for ``scheduler``, or a clear error after ``timeout_s``. Dask's own timeout
    does not cover a server that accepts the connection and never answers, so the
    connection is made in a daemon thread and abandoned when it overruns."""
    box = {}

    def connect():
        try:
            box["client"] = Client(scheduler, timeout=f"{timeout_s}s")
        except Exception as exc:  # noqa: BLE001 - reported below
            box["error"] = exc

    th = threading.Thread(target=connect, daemon=True)
    th.start()
    th.join(timeout_s + 1.0)
    if "client" in box:
        return box["client"]
    why = box.get("error", "no answer")
    raise ScenarioError(f"--scheduler: cannot reach {scheduler} within {timeout_s:g} s: "
                        f"{why}")


class CampaignStopped(RuntimeError):
    """The campaign could not go on (e.g. lost Dask workers); its finished rows are kept."""


def _run_dask(source, items, keep, log_period, chunk_size, scheduler, client, take, stop,
              timeout_s):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ScenarioError("--scheduler: needs the cluster extra: pip install "
                            "'usbl-homing[cluster]'") from None
    own = client is None
    if own:
        parse_scheduler(scheduler)
        client = _connect(Client, scheduler, timeout_s)
    try:
        n_workers = max(1, sum(w.get("nthreads", 1) for w in
                               client.scheduler_info().get("workers", {}).values()))
        size = chunk_size or batch_size(len(items), n_workers)
        chunks = [items[i:i + size] for i in range(0, len(items), size)]
        # a chunk lost with its worker is resubmitted (retries); past that the campaign stops
        futures = client.map(run_chunk, [source] * len(chunks), chunks,
                             [keep] * len(chunks), [log_period] * len(chunks), pure=False,
                             retries=2)
        try:
            for fut in as_completed(futures):
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker, lost scheduler, ...
                    client.cancel(futures)
                    raise CampaignStopped(f"a chunk of runs failed on the cluster ({exc!r}); "
                                          "the finished rows are kept") from None
                for row, pos, log in out:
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

CAMPAIGN_FILES = ("campaign.csv", "campaign.json", SETTINGS, "report.html", "runs")


def row_columns(sc):
    """campaign.csv's columns, known before any run: run, the drawn values, every summary
    metric (from a template run summary, so they cannot drift from ``Trajectory.summary``)."""
    from .runner import template_summary
    from .scenario import RANDOM_KEYS

    drawn = {key: np.zeros(RANDOM_KEYS[key]) for key in sc.random}
    return ["run", *flatten(template_summary(), drawn)]


class _Table:
    """campaign.csv opened for appending: one flushed line per finished run."""

    def __init__(self, path, columns, new):
        self.fh = open(path, "a", newline="")
        self.writer = csv.DictWriter(self.fh, fieldnames=columns, extrasaction="raise")
        if new:
            self.writer.writeheader()
            self.fh.flush()

    def append(self, row):
        self.writer.writerow({k: _cell(v) for k, v in row.items()})
        self.fh.flush()

    def close(self):
        self.fh.close()


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return v


def _open_table(out_dir, settings, sc, resume, log_period):
    """Validate DIR before any run and open its campaign.csv; with ``resume``, check that
    the settings match and read the rows already there (a line cut by a kill is dropped)."""
    import shutil

    from .output import OutputError, check_out_dir, read_csv_table, write_json

    out = check_out_dir(out_dir, known=CAMPAIGN_FILES, what="a campaign's files")
    table = out / "campaign.csv"
    columns = row_columns(sc)
    if resume:
        if not (out / SETTINGS).is_file() or not table.is_file():
            raise OutputError(f"--resume: {out} holds no campaign to resume (no {SETTINGS} "
                              "and campaign.csv)")
        old = json.loads((out / SETTINGS).read_text())
        for key, label in (("scenario", "scenario"), ("seed", "--seed"), ("runs", "--runs"),
                           ("log_period_s", "--log-period")):
            if old.get(key) != json.loads(json.dumps(settings[key])):
                raise OutputError(f"--resume: {label} differs from the campaign in {out} "
                                  f"(was {_short(old.get(key))}, now {_short(settings[key])})")
        _drop_partial_line(table)
        rows = {r["run"]: r for r in read_csv_table(table)}  # one per run
        return _Table(table, columns, new=False), [rows[k] for k in sorted(rows)]
    if table.exists():
        raise OutputError(f"--out: {out} holds a campaign already: add --resume to continue "
                          "it, or choose another directory")
    out.mkdir(parents=True, exist_ok=True)
    need = estimated_bytes(sc, settings["runs"], log_period)
    free = shutil.disk_usage(out).free
    if need > free:
        raise OutputError(f"--runs: the campaign's files would take about {need / 1e9:.3g} GB "
                          f"and {out} has {free / 1e9:.3g} GB free; run fewer runs"
                          + (" or a longer --log-period" if log_period else ""))
    write_json(out / SETTINGS, settings)
    return _Table(table, columns, new=True), []


def _short(value):
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _drop_partial_line(path):
    """Cut the file after its last complete line (a kill during a write leaves a partial one)."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as fh:
            fh.truncate(data.rfind(b"\n") + 1)


def _write_log(out, k, data):
    from .output import write_csv

    (out / "runs").mkdir(exist_ok=True)
    tmp = out / "runs" / f".run-{k}.csv.tmp"
    write_csv(tmp, data)  # the run.csv format (output.write_csv)
    os.replace(tmp, out / "runs" / f"run-{k}.csv")


def write_campaign(out_dir, result, plots=True):
    """campaign.json, the figures and report.html (and campaign.csv and runs/run-K.csv,
    unless the campaign already streamed them into this directory)."""
    from .output import write_csv_table, write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "campaign.csv").exists():
        write_csv_table(out / "campaign.csv", result.rows)
    write_json(out / "campaign.json", result.aggregates)
    for k, data in sorted(getattr(result, "logs", {}).items()):
        _write_log(out, k, data)
    figures = {}
    if plots and result.rows:
        from . import plots as plotting

        for name, fig in plotting.campaign_figures(result).items():
            figures[name] = out / f"{name}.png"
            fig.savefig(figures[name], dpi=110)
            plotting.close(fig)
    from .report import write_campaign_report

    write_campaign_report(out, result, figures)
