"""Compiled kernels survive a reinstall (usbl_homing.core.cache): a copy of the package at another
path, with new file times, loads what the first copy compiled; a change anywhere in the
package's source compiles afresh; NUMBA_CACHE_DIR still wins; old versions are pruned."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import usbl_homing
from usbl_homing.core import cache as _cache

# One small compiled function, called from a fresh interpreter: its cache hits and misses.
CODE = ("import json, numpy as np; from usbl_homing import rotations as r; "
        "r.quat_to_rotmat(np.array([1.0, 0.0, 0.0, 0.0])); s = r.quat_to_rotmat.stats; "
        "print(json.dumps([sum(s.cache_hits.values()), sum(s.cache_misses.values()), "
        "s.cache_path]))")


def install_copy(site):
    """The package's source at site/usbl_homing, as a fresh install (no __pycache__)."""
    shutil.copytree(Path(usbl_homing.__file__).parent, site / "usbl_homing",
                    ignore=shutil.ignore_patterns("__pycache__"))


def run(site, env):
    out = subprocess.run([sys.executable, "-c", CODE], env=dict(env, PYTHONPATH=str(site)),
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_reinstall_loads_what_the_first_install_compiled(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "NUMBA_CACHE_LOCATOR_CLASSES", "NUMBA_DISABLE_JIT")}
    env["USBL_HOMING_CACHE_DIR"] = str(tmp_path / "cache")
    first, second = tmp_path / "first", tmp_path / "second"
    install_copy(first)
    hits, misses, path = run(first, env)
    assert (hits, misses) == (0, 1)
    assert Path(path).is_relative_to(tmp_path / "cache")
    install_copy(second)  # another path, new files: a reinstall of the same source
    assert run(second, env) == [1, 0, path]
    # a change in another file of the package (rotations.py is untouched) compiles afresh
    scenario = second / "usbl_homing" / "scenario.py"
    scenario.write_text(scenario.read_text() + "\n# changed\n")
    hits, misses, changed = run(second, env)
    assert (hits, misses) == (0, 1) and changed != path
    # numba's own NUMBA_CACHE_DIR still decides where it goes
    hits, misses, numbas = run(second, dict(env, NUMBA_CACHE_DIR=str(tmp_path / "numba")))
    assert Path(numbas).is_relative_to(tmp_path / "numba") and misses == 1


def test_only_the_most_recent_versions_are_kept(tmp_path):
    for i in range(6):
        d = tmp_path / f"v{i}"
        d.mkdir()
        os.utime(d, (1000.0 + i, 1000.0 + i))
    _cache._prune(tmp_path, 3)  # room for the current version and the two most recent
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v4", "v5"]


def test_a_cache_directory_that_cannot_be_made_falls_back_to_numbas(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "NUMBA_CACHE_LOCATOR_CLASSES", "NUMBA_DISABLE_JIT")}
    (tmp_path / "a-file").write_text("")
    env["USBL_HOMING_CACHE_DIR"] = str(tmp_path / "a-file" / "cache")  # under a file
    install_copy(tmp_path / "site")
    hits, misses, path = run(tmp_path / "site", env)
    # numba's in-tree cache beside the function's file (quat_to_rotmat: core/geometry.py)
    assert Path(path) == tmp_path / "site" / "usbl_homing" / "core" / "__pycache__"
