"""Files of a run: run.csv (full double precision), summary.json."""

import csv
import importlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .simulation import COLUMNS


# run.csv is written and read by the first of these that is installed (``engine="auto"``):
# polars (the ``fast-csv`` extra, multithreaded), pyarrow, else numpy alone. Every engine
# writes each double so that it parses back to the same double (polars and pyarrow: the
# shortest such decimal; numpy: %.17g), nan as nan/NaN and -0.0 as -0 or -0.0, which all
# three readers (and Python's float) read back; only a NaN's sign and payload are lost.
CSV_ENGINES = ("polars", "pyarrow", "numpy")

# Numbers formatted per chunk of rows: the writers copy one chunk at a time (never the whole
# log, nor its whole text), so writing adds a few percent of a 1e6-row log to peak memory.
CSV_CHUNK_VALUES = {"polars": 1 << 22, "pyarrow": 1 << 20, "numpy": 1 << 16}


def csv_engine(engine="auto"):
    """The name of the library that writes and reads run.csv: ``engine`` itself if it is
    installed, or with "auto" the first installed of CSV_ENGINES."""
    if engine != "auto" and engine not in CSV_ENGINES:
        raise ValueError(f"engine: must be 'auto' or one of {', '.join(CSV_ENGINES)}, "
                         f"got {engine!r}")
    for name in CSV_ENGINES if engine == "auto" else (engine,):
        if name == "numpy":
            return name
        try:
            importlib.import_module(name)
            return name
        except ImportError:
            if engine != "auto":
                raise ValueError(f"engine: {name} is not installed (pip install "
                                 f"'usbl-homing[fast-csv]' brings polars), or use "
                                 f"engine='auto'") from None
    raise AssertionError("unreachable: numpy is always available")


def write_csv(path, traj, engine="auto"):
    """One row per logged instant under a header row of COLUMNS; every number written so that
    it reads back bit for bit (see CSV_ENGINES). ``traj``: a Trajectory, or an array of
    rows x len(COLUMNS). Written in chunks of rows (CSV_CHUNK_VALUES), by ``engine``
    ("auto": polars if installed, else pyarrow, else numpy; ``csv_engine()`` names it). A
    1e6-row log takes about 3 s with polars on 2 cores, about 18 s with numpy alone."""
    data = np.asarray(getattr(traj, "data", traj), dtype=np.float64)
    if data.ndim != 2 or data.shape[1] != len(COLUMNS):
        raise ValueError(f"traj: the log must be rows x {len(COLUMNS)} columns (COLUMNS), "
                         f"got shape {data.shape}")
    engine = csv_engine(engine)
    rows = max(1, CSV_CHUNK_VALUES[engine] // data.shape[1])
    blocks = (data[i:i + rows] for i in range(0, data.shape[0], rows))
    with open(path, "wb") as fh:
        fh.write((",".join(COLUMNS) + "\n").encode())
        {"polars": _write_polars, "pyarrow": _write_pyarrow, "numpy": _write_numpy}[engine](
            fh, blocks)


def _write_polars(fh, blocks):
    import polars as pl

    for block in blocks:  # polars formats one block on all cores
        columns = np.ascontiguousarray(block.T)
        pl.DataFrame(dict(zip(COLUMNS, columns))).write_csv(fh, include_header=False)


def _write_pyarrow(fh, blocks):
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    import pyarrow as pa
    import pyarrow.csv as pa_csv

    options = pa_csv.WriteOptions(include_header=False)

    def text(block):  # pyarrow's writer is single-threaded and releases the GIL
        columns = np.ascontiguousarray(block.T)
        sink = pa.BufferOutputStream()
        pa_csv.write_csv(pa.table(list(columns), names=list(COLUMNS)), sink,
                         write_options=options)
        return sink.getvalue()

    workers = os.cpu_count() or 1
    with ThreadPoolExecutor(workers) as pool:
        pending = deque()  # at most workers + 1 blocks in memory, written in order
        for block in blocks:
            pending.append(pool.submit(text, block))
            if len(pending) > workers:
                fh.write(pending.popleft().result())
        while pending:
            fh.write(pending.popleft().result())


def _write_numpy(fh, blocks):
    row = ",".join(["%.17g"] * len(COLUMNS))  # 17 significant digits round-trip a double
    for block in blocks:
        fh.write(("\n".join([row % tuple(r) for r in block.tolist()]) + "\n").encode())


def read_csv(path, engine="auto"):
    """The columns of a run.csv (any engine's, or an earlier version's) as a dict name ->
    float64 array, read by ``engine`` as in write_csv."""
    engine = csv_engine(engine)
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    if engine == "polars":
        import polars as pl

        frame = pl.read_csv(path, schema={name: pl.Float64 for name in header})
        empty = [name for name, count in zip(header, frame.null_count().row(0)) if count]
        if empty:
            raise ValueError(f"{path}: empty cells in column {empty[0]}")
        data = frame.to_numpy()
    elif engine == "pyarrow":
        import pyarrow as pa
        import pyarrow.csv as pa_csv

        table = pa_csv.read_csv(path, convert_options=pa_csv.ConvertOptions(
            column_types={name: pa.float64() for name in header},
            null_values=[""]))  # pyarrow would otherwise read NaN as a missing value
        empty = [name for name, column in zip(header, table.columns) if column.null_count]
        if empty:
            raise ValueError(f"{path}: empty cells in column {empty[0]}")
        data = np.column_stack([column.to_numpy() for column in table.columns])
    else:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, k] for k, name in enumerate(header)}


RUN_FILES = ("run.csv", "run.npz", "summary.json", "trajectory.png", "states.png",
             "observer.png")


def write_npz(path, traj):
    """The log as an uncompressed .npz: one float64 array per column of COLUMNS (exact, and
    about ten times faster to write and read than the CSV)."""
    np.savez(path, **{name: traj.data[:, k] for k, name in enumerate(COLUMNS)})


def read_run(path):
    """A run's log (run.csv or run.npz, or the directory holding one) as a dict
    name -> array."""
    path = Path(path)
    if path.is_dir():
        path = path / "run.npz" if (path / "run.npz").exists() else path / "run.csv"
    if path.suffix == ".npz":
        with np.load(path) as z:
            return {name: z[name] for name in z.files}
    return read_csv(path)


def check_out_dir(out_dir, known=RUN_FILES, option="--out", what="a run's outputs"):
    """Refuse an output directory that cannot take a run's (or campaign's) files: an empty
    path, a file, or a directory holding anything but the files of an earlier one
    (``known``, and figures), which writing would replace. Returns the Path."""
    if out_dir is None or str(out_dir).strip() == "":
        raise OutputError(f"{option}: must name a directory, got an empty path")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{option}: {out} exists and is not a directory")
    if out.is_dir():
        foreign = sorted(p.name for p in out.iterdir()
                         if p.name not in known and not p.name.endswith(".png"))
        if foreign:
            raise OutputError(f"{option}: {out} holds files that are not {what} "
                              f"({', '.join(foreign[:3])}); writing there would replace them: "
                              "choose a new or empty directory")
    return out


class OutputError(OSError):
    """An output location that cannot be used: the message names the option."""


def write_json(path, data):
    """Strict JSON (non-finite numbers as null, never NaN)."""
    from .runner import finite_or_none

    Path(path).write_text(json.dumps(finite_or_none(data), indent=2, allow_nan=False) + "\n")


def replace_dir(tmp, out):
    """Put the finished directory ``tmp`` at ``out``: the previous ``out`` (if any) is
    moved aside, then removed, so a crash leaves the old complete run or nothing there,
    never a mixture."""
    import shutil

    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_run(out_dir, traj, summary_extra=None, plots=True, log_format="csv"):
    """Write run.csv, summary.json and (unless ``plots`` is False) the figures into a
    temporary directory beside ``out_dir``, then rename it into place (a rerun replaces all
    of the previous files, stale figures included); return the summary dict. ``log_format``:
    "csv" (run.csv) or "npz" (run.npz, see ``write_npz``)."""
    import shutil

    out = check_out_dir(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        if log_format == "npz":
            write_npz(tmp / "run.npz", traj)
        else:
            write_csv(tmp / "run.csv", traj)
        summary = traj.summary()
        summary.update(summary_extra or {})
        write_json(tmp / "summary.json", summary)
        if plots:
            from . import plots as plotting  # matplotlib only when figures are wanted

            for name, fig in plotting.run_figures(traj).items():
                fig.savefig(tmp / f"{name}.png", dpi=110)
                plotting.close(fig)
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def write_csv_table(path, rows):
    """Rows (dicts) as CSV: the columns of the first row in order, then any others; floats
    in repr (round-trip) precision; None as an empty cell."""
    columns = []
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for row in rows:
            writer.writerow(["" if row.get(c) is None else repr(row[c]) if isinstance(
                row[c], float) else row[c] for c in columns])


def read_csv_table(path):
    """campaign.csv back as a list of dicts (numbers as float, booleans as bool)."""
    def value(text):
        if text == "":
            return None
        if text in ("True", "False"):
            return text == "True"
        try:
            return int(text)
        except ValueError:
            pass
        try:
            return float(text)
        except ValueError:
            return text

    with open(path, newline="") as fh:
        return [{k: value(v) for k, v in row.items()} for row in csv.DictReader(fh)]
