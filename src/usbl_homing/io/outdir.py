"""The output contract of every command that writes (run, paper, campaign, compare, export,
replay).

- The place is checked before any work (``check_place``): a directory that exists or can be
  created, writable, with room for the estimated output; an error names the option.
- A directory is new, empty, or holds only files this package wrote there, listed in the
  manifest it wrote (``MANIFEST``); anything else is refused in one line naming it, and
  nothing of it is removed or overwritten.
- Files are written through a temporary sibling and renamed into place (``staged_dir`` for a
  directory written whole, ``staged_files`` for files added to a directory in place); the
  temporaries are removed on every exit path, and those left by a process that was killed
  (SIGKILL) are removed by the next write to the same place.
- A directory replaced keeps its mode; a new one gets the umask's.
"""

import fnmatch
import json
import os
import re
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

from ..core.version import package_version

MANIFEST = ".usbl-homing-manifest.json"
WRITTEN_BY = "usbl-homing"
# temporaries: .NAME.tmp-PID-XXXX / .NAME.old-PID-XXXX beside a directory written whole,
# .usbl-homing-staging-PID-XXXX inside one written in place, .FILE.tmp-PID-XXXX beside a file
_TEMP = re.compile(r"\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>\d+)-[^/]*")
_STAGING = re.compile(r"\.usbl-homing-(staging|probe)-(?P<pid>\d+)-[^/]*")


class OutputError(OSError):
    """An output location that cannot be used: the message names the option."""


# ---------------------------------------------------------------- the manifest

def read_manifest(directory):
    """The manifest of ``directory`` (a dict with ``kind`` and ``files``), or None when it
    has none or one this package cannot have written (damaged, foreign)."""
    path = Path(directory) / MANIFEST
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError):
        return None
    if not (isinstance(data, dict) and data.get("written_by") == WRITTEN_BY
            and isinstance(data.get("files"), list)
            and all(isinstance(f, str) for f in data["files"])):
        return None
    return data


def write_manifest(directory, kind, files):
    """List ``files`` (relative paths; a pattern like ``runs/run-*.csv``; ``sub/*/`` for
    directories that carry their own manifest) as written by this package in ``directory``,
    merged with what its manifest listed already; written through a rename."""
    directory = Path(directory)
    old = read_manifest(directory)
    listed = list(old["files"]) if old else []
    listed += [f for f in files if f not in listed]
    data = {"written_by": WRITTEN_BY, "version": package_version(), "kind": kind,
            "files": listed}
    atomic_write(directory / MANIFEST, (json.dumps(data, indent=1) + "\n").encode())


def _ours(rel, patterns):
    return any(fnmatch.fnmatchcase(rel, p) for p in patterns if not p.endswith("/"))


def _own_temporary(name):
    m = _TEMP.fullmatch(name) or _STAGING.fullmatch(name)
    return m is not None


def foreign_entries(directory, limit=4):
    """Up to ``limit`` paths (relative, sorted) under ``directory`` that this package did not
    write there, by its manifest: every entry of a directory without a manifest; a file not
    listed; in a subdirectory listed as ``sub/*/``, what its own manifest does not list.
    Empty directories hold nothing and are not counted."""
    root = Path(directory)
    manifest = read_manifest(root)
    if manifest is None:  # not ours at all: its top-level entries
        return sorted(e.name for e in os.scandir(root))[:limit]
    patterns = manifest["files"]
    found = []

    def walk(d):
        for entry in sorted(os.scandir(d), key=lambda e: e.name):
            if len(found) >= limit:
                return
            rel = Path(entry.path).relative_to(root).as_posix()
            if rel == MANIFEST or _own_temporary(entry.name):
                continue
            if entry.is_dir(follow_symlinks=False):
                if any(fnmatch.fnmatchcase(rel + "/", p) for p in patterns if p.endswith("/")):
                    found.extend(f"{rel}/{x}" for x in foreign_entries(entry.path, limit))
                else:
                    walk(entry.path)
            elif not _ours(rel, patterns):
                found.append(rel)

    walk(root)
    return found[:limit]


def check_kind(out, kind, option="--out", what="writing"):
    """Refuse a directory whose manifest says it holds another kind of output."""
    manifest = read_manifest(out)
    if kind is None or manifest is None or manifest.get("kind") == kind:
        return
    raise OutputError(f"{option}: {out} holds a {manifest.get('kind')}'s files (written by "
                      f"usbl-homing); {what} would replace them: choose another directory")


def _refuse_foreign(out, option, foreign, what):
    more = "" if len(foreign) < 4 else ", ..."
    raise OutputError(f"{option}: {out} holds files usbl-homing did not write there "
                      f"({', '.join(foreign[:3])}{more}); {what} would replace or mix with them: "
                      "choose a new or empty directory")


# ---------------------------------------------------------------- the place

def _nearest_existing(path):
    p = Path(os.path.abspath(path))
    while not p.exists():
        p = p.parent
    return p


def _probe(directory, option, out):
    """Create and remove a file in ``directory``: the only sure test of writability (a
    read-only mount, permissions, a full inode table)."""
    try:
        fd, name = tempfile.mkstemp(prefix=f".usbl-homing-probe-{os.getpid()}-",
                                    dir=directory)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise OutputError(f"{option}: {out} cannot be written ({exc.strerror} in "
                          f"{directory}); choose a writable place") from None


def check_place(out, option="--out", need_bytes=0, what="writing", must_be_new=False,
                sibling=True, kind=None):
    """Refuse, before any work, a place that cannot take the output: an empty path, a file,
    a path under a file, a directory holding files this package did not write there (or
    any directory when ``must_be_new``), a place that cannot be written, or one without
    ``need_bytes`` free, or one holding another kind of output than ``kind`` (a run is
    never written over a campaign). ``sibling``: the output is written beside ``out`` and
    renamed, so its parent must be writable too. Returns the Path."""
    if out is None or str(out).strip() == "":
        raise OutputError(f"{option}: must name a directory, got an empty path")
    out = Path(out)
    if "\0" in str(out):
        raise OutputError(f"{option}: a path cannot hold a NUL character")
    try:
        exists = out.exists() or out.is_symlink()
    except OSError as exc:
        raise OutputError(f"{option}: {out} cannot be used ({exc.strerror})") from None
    if exists and must_be_new:
        raise OutputError(f"{option}: {out} exists; it writes a new directory: choose a new "
                          "path")
    if exists and not out.is_dir():
        raise OutputError(f"{option}: {out} exists and is not a directory")
    if out.is_dir():
        foreign = foreign_entries(out)
        if foreign:
            _refuse_foreign(out, option, foreign, what)
        check_kind(out, kind, option, what)
    base = _nearest_existing(out)
    if not base.is_dir():
        raise OutputError(f"{option}: {out} cannot be created: {base} is a file, not a "
                          "directory")
    _probe(out if out.is_dir() else base, option, out)
    if sibling and out.is_dir():
        _probe(_nearest_existing(out.parent), option, out)
    free = shutil.disk_usage(base).free
    if need_bytes > free:
        raise OutputError(f"{option}: the output would take about {_size(need_bytes)} and "
                          f"{base} has {_size(free)} free; free some space or choose "
                          "another place")
    return out


def _size(n):
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} bytes"


# ---------------------------------------------------------------- temporaries

def _alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep(out):
    """Remove the temporaries a killed process (one no longer running) left beside ``out``
    (and inside it); a previous ``out`` that was moved aside and not put back is put back
    first, so a kill between the two renames loses nothing."""
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        entries = list(os.scandir(parent))
    except OSError:
        entries = []
    for entry in entries:
        m = _TEMP.fullmatch(entry.name)
        if not m or m["name"] != out.name or _alive(int(m["pid"])) or not entry.is_dir():
            continue
        if m["kind"] == "old" and not out.exists() and (Path(entry.path) / out.name).is_dir():
            os.replace(Path(entry.path) / out.name, out)
        shutil.rmtree(entry.path, ignore_errors=True)
    for d in (out, out / "runs"):  # in place: staging directories, a log's temporary
        if not d.is_dir():
            continue
        for entry in os.scandir(d):
            m = _STAGING.fullmatch(entry.name) or _TEMP.fullmatch(entry.name)
            if m and not _alive(int(m["pid"])):
                if entry.is_dir(follow_symlinks=False):
                    shutil.rmtree(entry.path, ignore_errors=True)
                else:
                    os.unlink(entry.path)


def _umask_mode():
    mask = os.umask(0)
    os.umask(mask)
    return 0o777 & ~mask


@contextmanager
def signals_deferred():
    """SIGINT and SIGTERM held (in the main thread) while the block runs, then delivered:
    a rename sequence is never cut in the middle by a signal."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    old = {}

    def hold(signum, frame):
        got.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.getsignal(sig)
        signal.signal(sig, hold)
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(got):
            os.kill(os.getpid(), sig)


def atomic_write(path, data):
    """``data`` (bytes) at ``path`` through a temporary sibling and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        with _quiet():
            os.unlink(tmp)
        raise


@contextmanager
def _quiet():
    try:
        yield
    except OSError:
        pass


def _files_under(d):
    d = Path(d)
    return sorted(p.relative_to(d).as_posix() for p in d.rglob("*")
                  if not p.is_dir() and p.name != MANIFEST)


@contextmanager
def staged_dir(out, kind, option="--out", what="writing"):
    """A directory written whole: yields an empty temporary directory beside ``out``; when
    the block ends, its files are listed in its manifest and it replaces ``out`` (whose
    files must all be this package's; the previous ``out`` is moved aside, then removed, so
    a crash leaves the old complete output or the new one, never a mixture). The mode of a
    replaced ``out`` is kept. On any exception the temporary is removed."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sweep(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
    try:
        yield tmp
        write_manifest(tmp, kind, _files_under(tmp))
        with signals_deferred():
            if out.is_dir():  # checked again: the place may have changed during the work
                foreign = foreign_entries(out)
                if foreign:
                    _refuse_foreign(out, option, foreign, what)
                check_kind(out, kind, option, what)
            mode = (os.stat(out).st_mode & 0o7777) if out.is_dir() else _umask_mode()
            os.chmod(tmp, mode)
            _replace_dir(tmp, out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise _as_output_error(exc, out, option) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _replace_dir(tmp, out):
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
        os.replace(out, old / out.name)
    try:
        os.replace(tmp, out)
    except BaseException:
        if old is not None:
            os.replace(old / out.name, out)  # put the previous one back
            shutil.rmtree(old, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextmanager
def staged_files(out, kind, patterns=()):
    """Files added to the directory ``out`` in place: yields a temporary directory inside
    it; when the block ends, each file written there is renamed into ``out`` (a file it
    replaces must be listed in ``out``'s manifest) and listed in the manifest, with
    ``patterns``. On any exception the temporary is removed and nothing is replaced."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sweep(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".usbl-homing-staging-{os.getpid()}-", dir=out))
    try:
        yield tmp
        names = _files_under(tmp)
        manifest = read_manifest(out)
        listed = manifest["files"] if manifest else []
        clash = [n for n in names if (out / n).exists() and not _ours(n, listed)]
        if clash:
            _refuse_foreign(out, "--out", clash, "writing")
        write_manifest(out, kind, list(patterns) + names)
        with signals_deferred():
            for name in names:
                (out / name).parent.mkdir(parents=True, exist_ok=True)
                os.replace(tmp / name, out / name)
    except OSError as exc:
        raise _as_output_error(exc, out, "--out") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def start_dir(out, kind, patterns):
    """A new directory written in place (a campaign's): created (or an empty one taken)
    and its manifest written first, listing ``patterns``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_manifest(out, kind, patterns)
    return out


def os_error_line(exc):
    """An OSError as one line (an OutputError's message names its option)."""
    if isinstance(exc, OutputError):
        return str(exc)
    why = exc.strerror or str(exc)
    return f"{exc.filename}: {why}" if getattr(exc, "filename", None) else why


def _as_output_error(exc, out, option):
    if isinstance(exc, OutputError):
        return exc
    return OutputError(f"{option}: cannot write {out} ({exc.strerror or exc}"
                       f"{': ' + str(exc.filename) if exc.filename else ''})")
