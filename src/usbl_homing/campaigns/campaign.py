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

import copy
import csv
import hashlib
import io
import json
import math
import os
import shutil
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.stats import success_interval  # noqa: F401 (re-exported)
from ..io.outdir import OutputError
from ..engine.runner import ROW_STATUSES as STATUSES
from ..engine.runner import StopOnSignals, prepare_run, run_prepared
from ..scenario import ScenarioError, load_scenario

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


def run_chunk(source, items, keep, log_period, files=None):
    """A chunk of runs ``items = [(index, seed), ...]`` of the scenario ``source`` (a parsed
    TOML dict, so that it travels to other processes), run as batches; for Dask workers.
    ``files``: the text of each file the scenario names (``{"vehicle.file": text}``, see
    ``portable``), written to a temporary directory on the worker and loaded from there, so
    that a worker flies the campaign's vehicle whatever its working directory holds."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="usbl-homing-chunk-") as tmp:
        source = copy.deepcopy(source)
        for key, text in (files or {}).items():
            sec, name = key.split(".")
            path = Path(tmp) / f"{sec}-{name}.toml"
            path.write_text(text, encoding="utf-8")
            source[sec][name] = str(path)
        sc = load_scenario(source)
    out = []
    for row, pos, traj in run_batch(sc, items, keep, log_period):
        out.append((row, pos, None if traj is None else traj.data))
    return out


PERCENTILES = (5, 25, 50, 75, 95)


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
    from ..engine.simulation import COLUMNS

    size = runs * ROW_BYTES
    if log_period:
        rows = sc.t_max / max(log_period, sc.dt) + 2
        size += runs * rows * len(COLUMNS) * 20  # %.17g text
    return size


def run_campaign(scenario, runs, seed=0, workers=None, scheduler=None, sample=20,
                 log_period=None, chunk_size=None, progress=True, on_row=None,
                 client=None, out_dir=None, resume=False, timeout_s=30.0, base_dir=None,
                 worker_wait_s=None):
    """Run a campaign; returns a CampaignResult (rows sorted by run index).

    ``scenario``: preset name, file path or parsed dict. ``workers``: local threads (default:
    the CPU count). ``scheduler``: address of a Dask scheduler (``tcp://HOST:PORT``), or
    ``client``: a ``distributed.Client``. ``sample``: how many runs keep their positions for
    the overlay figure. ``log_period``: keep every run's log decimated to this period (s).
    ``on_row(row)`` is called as each run finishes. ``out_dir``: append each row to
    DIR/campaign.csv as it finishes (and write the settings first); ``resume``: continue the
    campaign in ``out_dir``, running only its missing runs. Ctrl-C or SIGTERM stops the
    campaign (no new runs; those in flight finish; a second signal stops them too) and
    returns what has finished, with ``interrupted`` set. ``base_dir``: what a dict
    scenario's relative file names are relative to (default: the working directory; a
    scenario file's own directory for a path). ``worker_wait_s``: how long a Dask campaign
    waits with no worker before it stops (CampaignStopped; default WORKER_WAIT_S).
    """
    check_campaign_args(runs, seed, workers, sample, log_period, chunk_size, scheduler)
    inp = scenario_input(scenario, base_dir)
    source = inp.source
    sc = inp.load()  # validate before starting anything
    settings = {"scenario": source, "seed": seed, "runs": runs, "log_period_s": log_period,
                "inputs": inp.fingerprint()}
    place = None
    if out_dir is not None:  # checked (a resume: locked and read) before any work
        place = _CampaignDir(out_dir, settings, sc, resume, log_period)
    own = None
    try:
        if scheduler is not None and client is None:  # reached before any file is made
            client = own = connect_scheduler(scheduler, timeout_s)
        table = None
        done_rows = []
        if place is not None:
            table, done_rows = place.open()
        result = _run(inp, sc, runs, seed, workers, scheduler, client, sample, log_period,
                      chunk_size, progress, on_row, out_dir, table, done_rows, timeout_s,
                      worker_wait_s)
    finally:
        if place is not None:
            place.close()
        if own is not None:
            own.close()
    return result


def _run(inp, sc, runs, seed, workers, scheduler, client, sample, log_period, chunk_size,
         progress, on_row, out_dir, table, done_rows, timeout_s, worker_wait_s):
    source = inp.source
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
            if client is not None:
                _run_dask(inp, list(items), keep, log_period, chunk_size, client, take, stop,
                          worker_wait_s)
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
            "backend": "dask" if client is not None else "local"}
    result.aggregates = aggregate(result.rows, runs, meta)
    return result


NAMED_FILES = ("vehicle.file",)  # the files a scenario names, relative to the scenario file


@dataclass
class ScenarioInput:
    """A campaign's scenario: ``source``, the parsed TOML as written, and ``base_dir``, the
    directory its relative file names (``vehicle.file``) are relative to: the scenario
    file's own directory (the working directory for a preset or a dict)."""
    source: dict
    base_dir: Path

    def files(self):
        """{key: absolute Path} of the files the scenario names."""
        out = {}
        for key in NAMED_FILES:
            sec, name = key.split(".")
            value = self.source.get(sec, {}).get(name) if isinstance(
                self.source.get(sec), dict) else None
            if isinstance(value, str) and value.strip():
                out[key] = Path(self.base_dir) / value
        return out

    def resolved(self):
        """The source with every named file as an absolute path (loadable anywhere)."""
        data = copy.deepcopy(self.source)
        for key, path in self.files().items():
            sec, name = key.split(".")
            data[sec][name] = str(path.absolute())
        return data

    def load(self):
        return load_scenario(self.resolved())

    def portable(self):
        """{key: text} of the named files, for ``run_chunk`` on another machine."""
        from ..scenario import _read_text

        return {key: _read_text(path, key) for key, path in self.files().items()}

    def fingerprint(self):
        """What shapes the runs: sha256 of the parsed scenario (canonical JSON), of the bytes
        of every file it names, and the package version."""
        from ..core.version import package_version

        canon = json.dumps(self.source, sort_keys=True, default=str)
        files = {}
        for key, path in self.files().items():
            try:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
            except OSError as exc:
                raise ScenarioError(f"{key}: cannot read {path} ({exc.strerror})") from None
            files[key] = {"path": self.source[key.split(".")[0]][key.split(".")[1]],
                          "sha256": digest}
        return {"scenario_sha256": hashlib.sha256(canon.encode()).hexdigest(),
                "files": files, "version": package_version()}


def scenario_input(scenario, base_dir=None):
    """The ScenarioInput of a preset name, a path to a TOML file or a parsed dict (whose
    relative file names are relative to ``base_dir``, default the working directory). A
    preset name is the preset even if a file or directory of that name exists: write
    ./NAME for the file."""
    import tomllib

    from ..scenario import _read_text, parse_toml, preset_text, scenario_presets

    if isinstance(scenario, dict):
        return ScenarioInput(scenario, Path(base_dir or ".").absolute())
    path = Path(str(scenario))
    if isinstance(scenario, str) and scenario in scenario_presets():
        text, where = preset_text(scenario), Path(base_dir or ".")
    elif path.is_file():
        # UTF-8, at most 50 MB: the loader's reader
        text, where = _read_text(path, str(scenario)), path.parent
    else:
        raise ScenarioError(f"{scenario}: no such scenario file or preset (presets: "
                            f"{', '.join(scenario_presets())})")
    try:
        data = parse_toml(text, str(scenario))  # no RecursionError, 64-bit integers
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{scenario}: TOML syntax error: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{scenario}: TOML nested too deeply") from None
    data.setdefault("name", path.stem if path.is_file() and scenario not in
                    scenario_presets() else str(scenario))
    return ScenarioInput(data, where.absolute())


def _source_dict(scenario):
    """The scenario as a parsed dict (see ``scenario_input``)."""
    return scenario_input(scenario).source


def batch_size(runs, workers):
    """Runs per batch: full blocks of lanes, but at least four batches per worker so the
    threads stay busy to the end."""
    from ..engine.lanes import LANES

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


def connect_scheduler(scheduler, timeout_s=30.0):
    """A ``distributed.Client`` for ``scheduler`` (tcp://HOST:PORT), or a clear error: at
    once when nothing listens there (a closed port refuses within milliseconds; one TCP
    connection, at most 5 s), after ``timeout_s`` otherwise. Dask's own timeout does not
    cover a server that accepts the connection and never answers, so the client is made in
    a daemon thread and abandoned when it overruns."""
    import socket

    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError("--scheduler: needs the cluster extra: pip install "
                            "'usbl-homing[cluster]'") from None
    parse_scheduler(scheduler)
    host, port = str(scheduler)[len("tcp://"):].rsplit(":", 1)
    try:
        socket.create_connection((host.strip("[]"), int(port)),
                                 timeout=min(5.0, timeout_s)).close()
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ScenarioError(f"--scheduler: cannot reach {scheduler} ({why}); is a Dask "
                            "scheduler running there?") from None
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


WORKER_WAIT_S = 30.0  # a Dask campaign with no worker for this long stops (CampaignStopped)


def _n_workers(client):
    try:
        return len(client.scheduler_info(n_workers=-1).get("workers", {}))
    except Exception:  # noqa: BLE001 - a lost scheduler: no worker
        return 0


def _run_dask(inp, items, keep, log_period, chunk_size, client, take, stop,
              worker_wait_s=None):
    """The runs as chunks on a Dask cluster, polled (so that a signal is seen within a
    fraction of a second): a chunk lost with its worker is resubmitted (retries); past that,
    or with no worker left for ``worker_wait_s``, the campaign stops (CampaignStopped)."""
    from distributed import as_completed

    wait_s = WORKER_WAIT_S if worker_wait_s is None else worker_wait_s
    n_workers = max(1, sum(w.get("nthreads", 1) for w in
                           client.scheduler_info().get("workers", {}).values()))
    size = chunk_size or batch_size(len(items), n_workers)
    chunks = [items[i:i + size] for i in range(0, len(items), size)]
    files = inp.portable()  # the named files' text travels with the chunks
    extra = ([files] * len(chunks),) if files else ()
    futures = client.map(run_chunk, [inp.source] * len(chunks), chunks,
                         [keep] * len(chunks), [log_period] * len(chunks), *extra,
                         pure=False, retries=2)
    pending = as_completed(futures)
    alone_since = None
    checked = 0.0
    try:
        while not pending.is_empty() and not stop.is_set():
            batch = pending.next_batch(block=False)
            if not batch:
                now = time.monotonic()
                if now - checked > 0.5:
                    checked = now
                    if _n_workers(client):
                        alone_since = None
                    elif alone_since is None:
                        alone_since = now
                    elif now - alone_since > wait_s:
                        raise CampaignStopped(
                            f"no Dask worker left at the scheduler for {wait_s:g} s; the "
                            "finished rows are kept (add --resume to continue)")
                time.sleep(0.05)
                continue
            for fut in batch:
                try:
                    # a result lost with its worker after the future was reported done is
                    # recomputed: the future is pending again, and is waited for again
                    out = fut.result(timeout=1.0)
                except TimeoutError:
                    pending.add(fut)
                    continue
                except Exception as exc:  # noqa: BLE001 - KilledWorker, lost scheduler, ...
                    raise CampaignStopped(f"a chunk of runs failed on the cluster ({exc!r}); "
                                          "the finished rows are kept") from None
                for row, pos, log in out:
                    take(row, pos, log)
                if stop.is_set():
                    break
    except KeyboardInterrupt:  # raised by on_row: stop as Ctrl-C does
        stop.set()
    finally:
        if stop.is_set() or not pending.is_empty():
            client.cancel(futures)


# ---------------------------------------------------------------- files

CAMPAIGN_FILES = ("campaign.csv", "campaign.json", SETTINGS, "report.html", "runs")
LOCK = ".usbl-homing.lock"
# what a campaign directory's manifest lists from the start (figures, campaign.json and
# report.html are added as they are written)
CAMPAIGN_PATTERNS = ("campaign.csv", SETTINGS, LOCK, "runs/run-*.csv")


def row_columns(sc):
    """campaign.csv's columns, known before any run: run, the drawn values, every summary
    metric (from a template run summary, so they cannot drift from ``Trajectory.summary``)."""
    from ..engine.runner import template_summary
    from ..scenario import RANDOM_KEYS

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


class CampaignLock:
    """An exclusive lock on a campaign directory (``flock`` on DIR/.usbl-homing.lock, so a
    killed holder releases it): one process at a time appends rows or writes the results.
    ``wait``: block until it is free, else refuse at once (OutputError naming ``option``)."""

    def __init__(self, out, option="--out", wait=False):
        import fcntl

        self.path = Path(out) / LOCK
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            holder = os.pread(self.fd, 32, 0).decode("ascii", "replace").strip()
            os.close(self.fd)
            raise OutputError(f"{option}: another usbl-homing process (pid {holder or '?'}) is "
                              f"writing the campaign in {out}; wait for it to end, or stop "
                              "it, then --resume") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def release(self):
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor releases the flock
            self.fd = None


def _refuse(text):
    raise OutputError(f"--resume: {text}")


class _CampaignDir:
    """The campaign's output directory: checked before any work (a resume: locked, and its
    settings, inputs and campaign.csv read and checked), then opened (``open``)."""

    def __init__(self, out_dir, settings, sc, resume, log_period):
        from ..io.outdir import check_place, read_manifest, sweep

        self.out = Path(out_dir) if str(out_dir).strip() else None
        self.settings, self.sc, self.resume = settings, sc, resume
        self.columns = row_columns(sc)
        self.lock = None
        self.rows = []
        self.empty = True
        if not resume:
            out = check_place(out_dir, what="a campaign", sibling=False, kind="campaign")
            self._check_new(out)
            need = estimated_bytes(sc, settings["runs"], log_period)
            free = shutil.disk_usage(_existing(out)).free
            if need > free:
                raise OutputError(
                    f"--runs: the campaign's files would take about {need / 1e9:.3g} GB and "
                    f"{out} has {free / 1e9:.3g} GB free; run fewer runs"
                    + (" or a longer --log-period" if log_period else ""))
            return
        out = self.out
        if out is None or not (out / SETTINGS).is_file():
            _refuse(f"{out_dir} holds no campaign to resume (no {SETTINGS})")
        if read_manifest(out) is None:
            _refuse(f"{out} holds no usbl-homing manifest (a campaign of an earlier version, "
                    "or not a campaign): start a new campaign in a new directory")
        check_place(out, option="--out", what="resuming", sibling=False, kind="campaign")
        self.lock = CampaignLock(out, "--resume")
        try:
            sweep(out)
            self._check_settings(out)
            self.rows, self.empty = _read_rows(out / "campaign.csv", self.columns, settings)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _check_new(out):
        if (out / "campaign.csv").exists() or (out / SETTINGS).exists():
            raise OutputError(f"--out: {out} holds a campaign already: add --resume to "
                              "continue it, or choose another directory")

    def _check_settings(self, out):
        path = out / SETTINGS
        try:
            old = json.loads(path.read_bytes().decode("utf-8"))
        except (OSError, ValueError) as exc:
            _refuse(f"{path} is damaged ({type(exc).__name__}: {_short(str(exc))}); it is not "
                    "the settings usbl-homing wrote: start a new campaign")
        if not isinstance(old, dict) or not {"scenario", "seed", "runs"} <= set(old):
            _refuse(f"{path} is damaged (not the settings of a campaign): start a new campaign")
        new = json.loads(json.dumps(self.settings, default=str))
        for key, label in (("scenario", "scenario"), ("seed", "--seed"), ("runs", "--runs"),
                           ("log_period_s", "--log-period")):
            if old.get(key) != new[key]:
                _refuse(f"{label} differs from the campaign in {out} (was "
                        f"{_short(old.get(key))}, now {_short(new[key])})")
        then, now = old.get("inputs"), new["inputs"]
        if not isinstance(then, dict) or not isinstance(then.get("files"), dict):
            _refuse(f"the campaign in {out} kept no fingerprint of its inputs (an earlier "
                    "version): start a new campaign")
        if then.get("version") != now["version"]:
            _refuse(f"the campaign in {out} was run by usbl-homing {then.get('version')}, this "
                    f"is {now['version']}: finish it with that version, or start anew")
        if then.get("scenario_sha256") != now["scenario_sha256"]:
            _refuse(f"the scenario differs from the campaign's in {out}")
        for key in sorted(set(then["files"]) | set(now["files"])):
            a, b = then["files"].get(key), now["files"].get(key)
            if a != b:
                name = (b or a or {}).get("path", "?") if isinstance(b or a, dict) else "?"
                _refuse(f"{key} {name!r} changed since the campaign in {out} started (sha256 "
                        f"{_digest(a)} then, {_digest(b)} now); resume with the same files, "
                        "or start a new campaign")

    def open(self):
        """campaign.csv opened for appending (a new campaign: the directory, its manifest,
        the lock and the settings made first); returns (table, rows already there)."""
        from ..io.outdir import start_dir
        from ..io.output import write_json

        if self.resume:
            table = self.out / "campaign.csv"
            if table.exists():
                _drop_partial_line(table)  # only now: a refused resume changes nothing
            return _Table(table, self.columns, new=self.empty), self.rows
        out = start_dir(self.out, "campaign", CAMPAIGN_PATTERNS)
        self.lock = CampaignLock(out, "--out")
        self._check_new(out)  # again, under the lock: of two fresh campaigns, one is refused
        write_json(out / SETTINGS, self.settings)
        return _Table(out / "campaign.csv", self.columns, new=True), []

    def close(self):
        if self.lock is not None:
            self.lock.release()
            self.lock = None


def _existing(path):
    p = Path(path).absolute()
    while not p.exists():
        p = p.parent
    return p


def _digest(entry):
    return entry.get("sha256", "?")[:12] if isinstance(entry, dict) else "none"


TEXT_COLUMNS = ("status", "message")  # every other column of campaign.csv holds numbers


def _read_rows(table, columns, settings):
    """The rows of campaign.csv, checked: the header must be this campaign's, every row one
    of its runs (run index and seed), once; a line cut by a kill is dropped. Returns (rows
    sorted by run, whether the file is empty: its header is still to be written)."""
    if not table.exists():
        return [], True
    raw = table.read_bytes()
    raw = raw[:raw.rfind(b"\n") + 1]  # a line cut by a kill: dropped when the table opens
    if not raw:
        return [], True
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        _refuse(f"{table} is damaged (not text at byte {exc.start}); it is not what "
                "usbl-homing wrote: repair it or start a new campaign")
    if "\0" in text:
        _refuse(f"{table} is damaged (a NUL byte at {text.index(chr(0))}): repair it or start "
                "a new campaign")
    reader = csv.reader(io.StringIO(text, newline=""))
    rows = {}
    try:
        header = next(reader)
        if header != columns:
            diff = next((i for i, (a, b) in enumerate(zip(header, columns)) if a != b),
                        min(len(header), len(columns)))
            got = header[diff] if diff < len(header) else "(none)"
            want = columns[diff] if diff < len(columns) else "(none)"
            _refuse(f"{table}'s header is not this campaign's (column {diff + 1} is "
                    f"{_short(got)}, expected {_short(want)}; {len(header)} columns, expected "
                    f"{len(columns)}): it was changed after usbl-homing wrote it; restore it "
                    "or start a new campaign")
        for cells in reader:
            where = f"{table} line {reader.line_num}"
            if cells == header:
                _refuse(f"{where} repeats the header: repair the file or start a new campaign")
            if len(cells) != len(columns):
                _refuse(f"{where} has {len(cells)} fields, expected {len(columns)}: repair or "
                        "remove the line, or start a new campaign")
            row = {k: _value(v) for k, v in zip(columns, cells)}
            k = row["run"]
            if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < settings["runs"]:
                _refuse(f"{where}: run {_short(cells[0])} is not a run of this campaign "
                        f"(0-{settings['runs'] - 1})")
            if row.get("seed") != run_seed(settings["seed"], k):
                _refuse(f"{where}: the seed is not run {k}'s ({run_seed(settings['seed'], k)})")
            if row.get("status") not in STATUSES:
                _refuse(f"{where}: status {_short(row.get('status'))} is not one of "
                        f"{', '.join(STATUSES)}")
            bad = next((c for c, v in row.items() if c not in TEXT_COLUMNS
                        and not (v is None or isinstance(v, (bool, int, float)))), None)
            if bad is not None:  # what the aggregates and the report read as numbers
                _refuse(f"{where}: {bad} = {_short(row[bad])} is not a number: repair the "
                        "line or start a new campaign")
            if k in rows:
                _refuse(f"{where} repeats run {k}: repair the file or start a new campaign")
            rows[k] = row
    except csv.Error as exc:
        _refuse(f"{table} is damaged ({exc}): repair it or start a new campaign")
    except StopIteration:
        return [], True
    return [rows[k] for k in sorted(rows)], False


def _value(text):
    from ..io.output import csv_cell_value

    return csv_cell_value(text)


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
    from ..io.output import write_csv

    (out / "runs").mkdir(exist_ok=True)
    tmp = out / "runs" / f".run-{k}.csv.tmp-{os.getpid()}-0"
    try:
        write_csv(tmp, data)  # the run.csv format (output.write_csv)
        os.replace(tmp, out / "runs" / f"run-{k}.csv")
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


def write_campaign(out_dir, result, plots=True):
    """campaign.json, the figures and report.html (and campaign.csv and runs/run-K.csv,
    unless the campaign already streamed them into this directory), each written through a
    temporary file and renamed; a directory holding files this package did not write is
    refused (outdir)."""
    from ..io.outdir import check_place, read_manifest, staged_files, start_dir
    from ..io.output import write_csv_table, write_json

    out = Path(out_dir)
    manifest = read_manifest(out) if out.is_dir() else None
    streamed = manifest is not None and (out / "campaign.csv").exists()
    if not streamed:
        check_place(out, what="a campaign", sibling=False, kind="campaign")
        if (out / "campaign.csv").exists():
            raise OutputError(f"--out: {out} holds a campaign already: choose another "
                              "directory")
        start_dir(out, "campaign", CAMPAIGN_PATTERNS)
    lock = CampaignLock(out, wait=True)
    try:
        with staged_files(out, "campaign") as tmp:
            if not streamed:
                write_csv_table(tmp / "campaign.csv", result.rows)
            write_json(tmp / "campaign.json", result.aggregates)
            sc = getattr(result, "scenario", None)
            if sc is not None:  # the campaign's own record, as a run's (scenario_record)
                from ..core.version import package_version
                from ..scenario import scenario_record

                seed = (result.aggregates or {}).get("seed", 0)
                text, files = scenario_record(sc, seed, package_version(), rebuild=[
                    f"The campaign: usbl-homing campaign scenario.toml --seed {seed} ...; run k:",
                    "usbl-homing run scenario.toml --seed <campaign.csv's seed of run k>."])
                (tmp / "scenario.toml").write_text(text)
                for name, data in files.items():
                    (tmp / name).write_bytes(data)
            for k, data in sorted(getattr(result, "logs", {}).items()):
                _write_log(tmp, k, data)
            figures = {}
            if plots and result.rows:
                from ..io import plots as plotting

                for name, fig in plotting.campaign_figures(result).items():
                    figures[name] = tmp / f"{name}.png"
                    fig.savefig(figures[name], dpi=110)
                    plotting.close(fig)
            from ..io.report import write_campaign_report

            write_campaign_report(tmp, result, figures)
    finally:
        lock.release()
