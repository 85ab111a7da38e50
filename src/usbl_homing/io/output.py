"""Files of a run: run.csv (full double precision), summary.json."""

import csv
import importlib
import json
import math
import os
from fractions import Fraction
from pathlib import Path

import numba
import numpy as np

from ..core.jit import njit_inline
from .outdir import OutputError, _replace_dir, atomic_write, check_place, staged_dir
from ..engine.simulation import COLUMNS


# run.csv. Writers (``engine`` of write_csv): "numba", a compiled %.17g on all cores
# (below), and "numpy", Python's own %.17g, write the same bytes; "polars" (the fast-csv
# extra) writes the shortest decimal that reads back to the same double. Every writer's text
# reads back bit for bit (nan as nan/NaN, -0.0 as -0/-0.0; a NaN's sign and payload are
# lost). Readers (``engine`` of read_csv): "polars", else numpy's loadtxt.
CSV_WRITERS = ("numba", "numpy", "polars")
CSV_READERS = ("polars", "numpy")
# "auto" writes a log of fewer numbers with numpy (same bytes): it needs no compiling, which
# costs about 1.5 s once per environment, more than numpy takes (0.3 us a number) below this.
CSV_COMPILED_MIN_VALUES = 2_000_000
# Numbers formatted per chunk of rows: a writer holds one chunk's copy and text at a time
# (never the whole log or its whole text), a few percent of a 1e6-row log.
CSV_CHUNK_VALUES = {"numba": 1 << 18, "numpy": 1 << 16, "polars": 1 << 22}


def _choose(engine, engines, argument="engine"):
    if engine not in ("auto",) + engines:
        raise ValueError(f"{argument}: must be 'auto' or one of {', '.join(engines)}, got "
                         f"{engine!r}")
    if engine == "polars":
        try:
            importlib.import_module("polars")
        except ImportError:
            raise ValueError(f"{argument}: polars is not installed (pip install "
                             "'usbl-homing[fast-csv]'), or use engine='auto'") from None
    return engine


def csv_writer(engine="auto", values=CSV_COMPILED_MIN_VALUES):
    """The writer write_csv uses for a log of ``values`` numbers: ``engine`` itself, or for
    "auto" numba's (numpy's for a small log, or when NUMBA_DISABLE_JIT=1)."""
    if _choose(engine, CSV_WRITERS) != "auto":
        return engine
    compiled = not numba.config.DISABLE_JIT and values >= CSV_COMPILED_MIN_VALUES
    return "numba" if compiled else "numpy"


def csv_reader(engine="auto"):
    """The reader read_csv uses: ``engine`` itself, or for "auto" polars if it is installed
    (about twice as fast as numpy's loadtxt), else numpy."""
    if _choose(engine, CSV_READERS) != "auto":
        return engine
    try:
        importlib.import_module("polars")
        return "polars"
    except ImportError:
        return "numpy"


def write_csv(path, traj, engine="auto"):
    """One row per logged instant under a header row of COLUMNS, every number written so
    that it reads back bit for bit (see CSV_WRITERS). ``traj``: a Trajectory, or an array of
    rows x len(COLUMNS). Written in chunks of rows by ``csv_writer(engine)``: a 1e6-row log
    takes about 2.5 s with numba on 2 cores (docs/outputs.md), 23 s with numpy alone."""
    data = np.asarray(getattr(traj, "data", traj), dtype=np.float64)
    if data.ndim != 2 or data.shape[1] != len(COLUMNS):
        raise ValueError(f"traj: the log must be rows x {len(COLUMNS)} columns (COLUMNS), "
                         f"got shape {data.shape}")
    engine = csv_writer(engine, data.size)
    rows = max(1, CSV_CHUNK_VALUES[engine] // data.shape[1])
    blocks = (data[i:i + rows] for i in range(0, data.shape[0], rows))
    with open(path, "wb") as fh:
        fh.write((",".join(COLUMNS) + "\n").encode())
        {"numba": _write_numba, "polars": _write_polars, "numpy": _write_numpy}[engine](
            fh, blocks, min(rows, data.shape[0]))


def _write_numpy(fh, blocks, rows):
    row = ",".join(["%.17g"] * len(COLUMNS))  # 17 significant digits round-trip a double
    for block in blocks:
        fh.write(("\n".join([row % tuple(r) for r in block.tolist()]) + "\n").encode())


def _write_polars(fh, blocks, rows):
    import polars as pl

    for block in blocks:  # polars formats one block on all cores
        columns = np.ascontiguousarray(block.T)
        pl.DataFrame(dict(zip(COLUMNS, columns))).write_csv(fh, include_header=False)


def _write_numba(fh, blocks, rows):
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    workers = os.cpu_count() or 1
    free = [np.empty(rows * len(COLUMNS) * (_CELL_WIDTH + 1), np.uint8)
            for _ in range(workers + 1)]  # text buffers, reused: at most workers + 1 blocks

    def text_of(block, text):  # the kernel releases the GIL: the workers run in parallel
        return text, _format_rows(np.ascontiguousarray(block), text)

    with ThreadPoolExecutor(workers) as pool:
        pending = deque()
        for block in blocks:
            if not free:  # write the oldest block (in order) while the others are formatted
                text, end = pending.popleft().result()
                fh.write(text[:end])
                free.append(text)
            pending.append(pool.submit(text_of, block, free.pop()))
        while pending:
            text, end = pending.popleft().result()
            fh.write(text[:end])


# The compiled %.17g: a double a = m 2^e (m in [0.5, 1)) is n 10^(k-16), n the 17-digit
# integer nearest a 10^(16-k); 17 significant digits always read back to the same double.
# a 10^(16-k) is computed in double-double arithmetic from 10^q = (hi + lo) 2^g (tables
# below, exact to 2^-106): n is within about 1e-14 of the exact value, which reads back to
# the same double whichever way such a near-tie rounds; the tests find the text byte for
# byte Python's "%.17g" (random bit patterns, decimal ties of the 17th digit).
_Q_MIN, _Q_MAX = -300, 350  # q = 16 - k for every double, k in [-324, 308]
_CELL_WIDTH = 24  # the longest %.17g of a double, e.g. -2.2250738585072014e-308


def _powers_of_ten():
    hi = np.empty(_Q_MAX - _Q_MIN + 1)
    lo, g = np.empty_like(hi), np.empty(hi.size, np.int64)
    for i, q in enumerate(range(_Q_MIN, _Q_MAX + 1)):
        p = Fraction(10) ** q
        g[i] = p.numerator.bit_length() - p.denominator.bit_length()
        f = p / Fraction(2) ** int(g[i])
        if f < 1:
            g[i] -= 1
            f *= 2
        hi[i] = float(f)
        lo[i] = float(f - Fraction(hi[i]))
    return hi, lo, g


_P10_HI, _P10_LO, _P10_G = _powers_of_ten()
_TEN, _E4, _E8 = np.uint64(10), np.uint64(10**4), np.uint64(10**8)  # unsigned: fast division
_DIGIT_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), np.uint8).copy()


@njit_inline
def _two_product(a, b):
    """a b = p + err exactly (Dekker's product, no fused multiply-add needed)."""
    c = 134217729.0 * a
    a_hi = c - (c - a)
    a_lo = a - a_hi
    c = 134217729.0 * b
    b_hi = c - (c - b)
    b_lo = b - b_hi
    p = a * b
    return p, ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


@njit_inline
def _digits17(a):
    """(n, k): a > 0 finite is n 10^(k-16) rounded to nearest, 10^16 <= n < 10^17."""
    m, e = math.frexp(a)
    k = int(math.floor((e - 1) * 0.30102999566398120))  # log10 2^(e-1) <= log10 a: k or k - 1
    while True:
        i = 16 - k - _Q_MIN
        p, err = _two_product(m, _P10_HI[i])
        err += m * _P10_LO[i]
        s = p + err
        err -= s - p
        scale = np.float64(np.int64(1) << (e + _P10_G[i]))  # 2^49..2^61 (exact)
        n = np.int64(s * scale) + np.int64(np.rint(err * scale))  # rint: ties to even
        if n < 10**16:
            k -= 1
        elif n > 10**17:
            k += 1
        elif n == 10**17:
            return np.uint64(10**16), k + 1
        else:
            return np.uint64(n), k


@njit_inline
def _put4(out, pos, c):
    a, b = c // 100, c % 100
    out[pos] = _DIGIT_PAIRS[2 * a]
    out[pos + 1] = _DIGIT_PAIRS[2 * a + 1]
    out[pos + 2] = _DIGIT_PAIRS[2 * b]
    out[pos + 3] = _DIGIT_PAIRS[2 * b + 1]


@njit_inline
def _put17(out, pos, n):
    """The 17 digits of n at out[pos:pos + 17], in independent parts (short chains)."""
    top, low8 = n // _E8, n % _E8
    mid8 = top % _E8
    out[pos] = 48 + top // _E8
    _put4(out, pos + 1, mid8 // _E4)
    _put4(out, pos + 5, mid8 % _E4)
    _put4(out, pos + 9, low8 // _E4)
    _put4(out, pos + 13, low8 % _E4)


@njit_inline
def _shift_left(out, pos, dot):
    """The ``dot`` digits at out[pos + 1:] moved to out[pos:] (the digits are written one
    place to the right, so that a decimal point can follow the first ``dot`` of them)."""
    for j in range(dot):
        out[pos + j] = out[pos + 1 + j]


@njit_inline
def _format_g17(x, out, pos):
    """x as "%.17g" % x at out[pos:]; the new end."""
    if x != x:
        out[pos], out[pos + 1], out[pos + 2] = 110, 97, 110  # nan
        return pos + 3
    if x < 0 or (x == 0 and math.copysign(1.0, x) < 0):
        out[pos] = 45  # -
        pos += 1
        x = -x
    if x == 0:
        out[pos] = 48
        return pos + 1
    if x == math.inf:
        out[pos], out[pos + 1], out[pos + 2] = 105, 110, 102  # inf
        return pos + 3
    n, k = _digits17(x)
    if -4 <= k < 0:  # 0.000ddd
        out[pos], out[pos + 1] = 48, 46
        pos += 2
        for _ in range(-k - 1):
            out[pos] = 48
            pos += 1
        _put17(out, pos, n)
        nd = 17
        while out[pos + nd - 1] == 48:  # %g drops trailing zeros (the first digit is not 0)
            nd -= 1
        return pos + nd
    _put17(out, pos + 1, n)  # one place to the right: room for the point
    nd = 17
    while out[pos + nd] == 48:
        nd -= 1
    if 0 <= k < 17:
        _shift_left(out, pos, k + 1)
        if nd <= k + 1:  # an integer: its k + 1 digits
            return pos + k + 1
        out[pos + k + 1] = 46
        return pos + nd + 1
    out[pos] = out[pos + 1]  # d.ddde±xx, or de±xx
    if nd > 1:
        out[pos + 1] = 46
        pos += nd + 1
    else:
        pos += 1
    out[pos] = 101  # e
    out[pos + 1] = 45 if k < 0 else 43
    k = abs(k)
    pos += 2
    if k >= 100:
        out[pos] = 48 + k // 100
        pos += 1
    out[pos], out[pos + 1] = 48 + (k // 10) % 10, 48 + k % 10
    return pos + 2


@numba.njit(cache=True, nogil=True)
def _format_rows(block, text):
    """The CSV lines of ``block`` into text[:end]; returns end."""
    rows, cols = block.shape
    pos = 0
    for r in range(rows):
        for c in range(cols):
            pos = _format_g17(block[r, c], text, pos)
            text[pos] = 44 if c < cols - 1 else 10  # , or newline
            pos += 1
    return pos


def read_csv(path, engine="auto"):
    """The columns of a run.csv (any writer's, or an earlier version's) as a dict name ->
    float64 array, read by ``csv_reader(engine)``."""
    engine = csv_reader(engine)
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    if engine == "polars":
        import polars as pl

        frame = pl.read_csv(path, schema={name: pl.Float64 for name in header})
        empty = [name for name, count in zip(header, frame.null_count().row(0)) if count]
        if empty:
            raise ValueError(f"{path}: empty cells in column {empty[0]}")
        data = frame.to_numpy()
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


def check_out_dir(out_dir, known=None, option="--out", what="writing a run",
                  need_bytes=0, kind="run"):
    """Refuse, before any work, an output directory that cannot take a run's files (see
    ``outdir.check_place``: an empty path, a file, a directory holding files this package
    did not write there, a place that cannot be written or lacks room). Returns the Path.
    (``known`` is no longer used: what is ours is what the directory's manifest lists.)"""
    return check_place(out_dir, option=option, need_bytes=need_bytes, what=what, kind=kind)


def estimated_run_bytes(sc, log_format="csv", plots=True):
    """About what a run's files take: its logged rows (24 characters or 8 bytes a number)
    and the figures (about 1 MB)."""
    rows = sc.t_max / (sc.dt * max(1, sc.log_every)) + 3
    size = rows * len(COLUMNS) * (8 if log_format == "npz" else 25)
    return int(size + (1_500_000 if plots else 10_000))


def write_json(path, data):
    """Strict JSON (non-finite numbers as null, never NaN), written through a rename."""
    from ..engine.runner import finite_or_none

    text = json.dumps(finite_or_none(data), indent=2, allow_nan=False) + "\n"
    atomic_write(path, text.encode())


def replace_dir(tmp, out):
    """Put the finished directory ``tmp`` at ``out`` (see ``outdir``): the previous ``out``
    (if any) is moved aside, then removed, so a crash leaves the old complete run or the
    new one there, never a mixture."""
    _replace_dir(Path(tmp), Path(out))


def write_run(out_dir, traj, summary_extra=None, plots=True, log_format="csv", record=None):
    """Write run.csv, summary.json and (unless ``plots`` is False) the figures into a
    temporary directory beside ``out_dir``, then rename it into place (a rerun replaces all
    of the previous files, stale figures included; a directory holding files this package
    did not write is refused, see ``outdir``); return the summary dict. ``log_format``:
    "csv" (run.csv) or "npz" (run.npz, see ``write_npz``). ``record``: the run's own
    scenario (``scenario.scenario_record``: its text and the files it names), written as
    scenario.toml beside the log so the directory rebuilds the run."""
    out = check_out_dir(out_dir)
    with staged_dir(out, "run", what="writing a run") as tmp:
        if log_format == "npz":
            write_npz(tmp / "run.npz", traj)
        else:
            write_csv(tmp / "run.csv", traj)
        summary = traj.summary()
        summary.update(summary_extra or {})
        write_json(tmp / "summary.json", summary)
        if record is not None:
            text, files = record
            (tmp / "scenario.toml").write_text(text)
            for name, data in files.items():
                (tmp / name).write_bytes(data)
        if plots:
            from . import plots as plotting

            for name, fig in plotting.run_figures(traj).items():
                fig.savefig(tmp / f"{name}.png", dpi=110)
                plotting.close(fig)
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


def csv_cell_value(text):
    """A campaign.csv cell back as a value: "" as None, True/False, int, float, else text."""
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


def read_csv_table(path):
    """campaign.csv back as a list of dicts (numbers as float, booleans as bool)."""
    with open(path, newline="") as fh:
        return [{k: csv_cell_value(v) for k, v in row.items()} for row in csv.DictReader(fh)]
