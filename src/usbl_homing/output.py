"""Files of a run: run.csv (full double precision), summary.json."""

import csv
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .simulation import COLUMNS


def write_csv(path, traj):
    """One row per logged instant, a header row, every number round-trippable (%.17g)."""
    np.savetxt(path, traj.data, delimiter=",", fmt="%.17g", header=",".join(COLUMNS),
               comments="")


def read_csv(path):
    """The columns of a run.csv as a dict name -> array."""
    with open(path) as fh:
        header = fh.readline().strip().split(",")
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
