"""Where numba keeps this package's compiled kernels: one directory per version of the
package's whole source, in the user's cache directory, so that a reinstall of the same
source (a new virtual environment, ``pip install --force-reinstall``, a CI run) loads the
kernels instead of compiling them again.

numba's default keeps them in ``__pycache__`` beside each installed file, which a reinstall
deletes. The directory is named by a hash of every file of the package, not of each file
alone: numba compiles a callee into its callers, so a change in one file must not leave a
caller compiled with the old callee. Old versions beyond the last ``KEEP`` are removed.

``NUMBA_CACHE_DIR`` still wins (numba's own setting, e.g. an empty one for a fresh
environment); ``USBL_HOMING_CACHE_DIR`` moves this cache; a directory that cannot be written
falls back to numba's default, as does a numba without ``NUMBA_CACHE_LOCATOR_CLASSES``
(0.68 has it) or a user's own list of locators there.
"""

import hashlib
import os
import shutil
from pathlib import Path

from numba.core import caching, config

PACKAGE = Path(__file__).resolve().parent.parent  # the package root (this file is in core/)
KEEP = 3  # source versions kept in the cache root (each up to about 13 MB)


def source_hash():
    """A hash of the package's files (sources and data: a compiled function keeps the values
    of the globals it reads), each file's relative path and bytes; caches and bytecode left
    out."""
    h = hashlib.sha256()
    for path in sorted(PACKAGE.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            h.update(path.relative_to(PACKAGE).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:20]


SOURCE_HASH = source_hash()


def cache_root():
    """$USBL_HOMING_CACHE_DIR, else the platform's user cache directory for usbl-homing."""
    if os.environ.get("USBL_HOMING_CACHE_DIR"):
        return Path(os.environ["USBL_HOMING_CACHE_DIR"])
    try:
        from numba.misc.appdirs import AppDirs  # what numba's own user-wide cache uses
    except ImportError:
        return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "usbl-homing"
    return Path(AppDirs(appname="usbl-homing", appauthor=False).user_cache_dir)


def cache_dir():
    """This source version's directory."""
    return cache_root() / SOURCE_HASH


_BASE = getattr(caching, "UserWideCacheLocator", None)


if _BASE is not None:
    class PackageCacheLocator(_BASE):
        """numba's locator for this package's functions (see the module's docstring)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            sub = Path(py_file).resolve().parent.relative_to(PACKAGE)
            self._cache_path = str(cache_dir() / sub)

        def get_source_stamp(self):
            return SOURCE_HASH

        @classmethod
        def from_function(cls, py_func, py_file):
            if not Path(py_file).resolve().is_relative_to(PACKAGE):
                return None  # another package's function: numba's own locators
            return super().from_function(py_func, py_file)  # None if not writable


def _prune(root, keep):
    """Keep ``keep`` source versions under ``root``, the current one and the most recently
    used others; remove the rest."""
    try:
        versions = sorted((p for p in root.iterdir() if p.is_dir() and p.name != SOURCE_HASH),
                          key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for old in versions[keep - 1:]:
        shutil.rmtree(old, ignore_errors=True)


def install():
    """Put PackageCacheLocator after numba's NUMBA_CACHE_DIR locator and before its
    defaults, unless the user chose the locators or this numba cannot; returns whether it
    did. Called by _jit before any function is decorated."""
    if _BASE is None or not hasattr(config, "CACHE_LOCATOR_CLASSES"):
        return False
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    defaults = getattr(impl, "_locator_classes", None)
    if config.CACHE_LOCATOR_CLASSES or not defaults:
        return False
    defaults = [c.__name__ for c in defaults]
    first = [n for n in defaults if n == "UserProvidedCacheLocator"]
    config.CACHE_LOCATOR_CLASSES = ",".join(
        first + [f"{__name__}.PackageCacheLocator"] + [n for n in defaults if n not in first])
    if not config.CACHE_DIR:
        root = cache_root()
        _prune(root, KEEP)
        try:  # mark this version as used (pruning keeps the most recent)
            cache_dir().mkdir(parents=True, exist_ok=True)
            os.utime(cache_dir())
        except OSError:
            pass
    return True
