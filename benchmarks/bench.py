"""Speed of the compiled engine against its goals, measured side by side in one run and
printed as ratios (no timed assertions: machines are noisy; the machine and its load are
printed first).

    python benchmarks/bench.py [--runs 1000] [--workers 2] [--quick]

1. a campaign of N paper-3 runs on W local workers: wall time (goal: 1000 runs <= 3 s), and
   on one thread, 64 runs as one batch of lanes against the same runs one at a time;
2. paper-1 in continuous mode, compiled: plant steps per second (goal >= 1e6);
3. the README's first command in a fresh environment (an empty numba cache, compile
   included) against a later process that loads the cache (goal <= 10 s); and (3b) after a
   reinstall of the same source, which loads the package's own cache (usbl_homing.core.cache);
4. a 1e6-row run log written as run.csv and as run.npz, and the peak memory of the run and
   the write against the size of the log (goals: <= 3 s, <= 1.2x);
5. one paper-3 run compiled against NUMBA_DISABLE_JIT=1 on the same first 60 s.
"""

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time

CHILD = r"""
import json, sys, time, dataclasses
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.runner import simulate
sc = load_scenario(sys.argv[1])
if sys.argv[2] != "full":
    sc = dataclasses.replace(sc, t_max=float(sys.argv[2]))
simulate(dataclasses.replace(sc, t_max=1.0), seed=0)  # compile or load the cache
best = None
for _ in range(int(sys.argv[3])):
    t = time.perf_counter()
    traj = simulate(sc, seed=0)
    wall = time.perf_counter() - t
    best = wall if best is None else min(best, wall)
print(json.dumps({"steps": traj.steps, "wall": best}))
"""

LANES_CHILD = r"""
import json, time
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.runner import simulate, simulate_batch
from usbl_homing.campaigns.campaign import run_seed
sc = load_scenario("paper-3")
seeds = [run_seed(1, k) for k in range(64)]
simulate_batch(sc, seeds[:2], [10 ** 12] * 2)  # compile or load the cache
t = time.perf_counter()
batch = simulate_batch(sc, seeds, [10 ** 12] * 64)
tb = time.perf_counter() - t
t = time.perf_counter()
for s in seeds:
    simulate(sc, seed=s, log_every=10 ** 12)
ts = time.perf_counter() - t
print(json.dumps({"batch": tb, "single": ts, "steps": sum(x.steps for x in batch)}))
"""

FIRST = r"""
import subprocess, sys, tempfile, time
t = time.perf_counter()
with tempfile.TemporaryDirectory() as out:
    subprocess.run([sys.executable, "-m", "usbl_homing.cli", "-q", "run", "paper-1", "--out",
                    out + "/p1"], check=True)
print(time.perf_counter() - t)
"""

LOG = r"""
import json, sys, time, dataclasses, tempfile, tracemalloc
from pathlib import Path
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.runner import simulate
from usbl_homing.io.output import write_csv, write_npz
sc = load_scenario("paper-3")
sc = dataclasses.replace(sc, log_every=1, t_max=10000.0,
                         target_ned=sc.target_ned * 20)  # 1e6 plant steps, no arrival
simulate(dataclasses.replace(sc, t_max=1.0))
tracemalloc.start()  # numpy reports its buffers to tracemalloc: the peak of what was allocated
traj = simulate(sc)
log_bytes = traj.data.nbytes
out = {"rows": traj.data.shape[0], "log_mb": log_bytes / 1e6}
with tempfile.TemporaryDirectory() as d:
    if sys.argv[1] == "csv":  # compile the CSV writer or load its cache, untimed
        write_csv(Path(d) / "warm.csv", traj.data[:100], engine="numba")
    t = time.perf_counter(); write_npz(Path(d) / "run.npz", traj); out["npz_s"] = time.perf_counter() - t
    if sys.argv[1] == "csv":
        t = time.perf_counter(); write_csv(Path(d) / "run.csv", traj); out["csv_s"] = time.perf_counter() - t
out["peak_over_log"] = tracemalloc.get_traced_memory()[1] / log_bytes
print(json.dumps(out))
"""


def child(env, scenario, t_max, repeat=1):
    out = subprocess.run([sys.executable, "-c", CHILD, scenario, str(t_max), str(repeat)],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def verdict(ok):
    return "met" if ok else "NOT met"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--quick", action="store_true", help="100 runs, no CSV of 1e6 rows")
    args = ap.parse_args()
    runs = 100 if args.quick else args.runs
    load = os.getloadavg()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, {platform.platform()}; load average before the "
          f"benchmark {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"({'busy' if load[0] > 0.5 else 'quiet'})")
    env = dict(os.environ)

    from usbl_homing.campaigns.campaign import run_campaign

    run_campaign("paper-3", 2, seed=0, workers=1, progress=False)  # warm
    t = time.perf_counter()
    res = run_campaign("paper-3", runs, seed=1, workers=args.workers, progress=False, sample=0)
    wall = time.perf_counter() - t
    steps = sum(r["steps"] for r in res.rows)
    per_1000 = wall * 1000 / runs
    print(f"[1] {runs} paper-3 runs on {args.workers} workers: {wall:.1f} s wall "
          f"({steps / wall:,.0f} vehicle-steps/s); per 1000 runs {per_1000:.1f} s against the "
          f"goal 3 s: {per_1000 / 3:.1f}x too slow, {verdict(per_1000 <= 3)}")

    lanes = json.loads(subprocess.run([sys.executable, "-c", LANES_CHILD], env=env,
                                      capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1])
    gain = lanes["single"] / lanes["batch"]
    print(f"[1b] one thread, 64 paper-3 runs: one batch of 64 lanes {lanes['batch']:.2f} s, "
          f"one run at a time {lanes['single']:.2f} s: batching {gain:.2f}x "
          f"({lanes['steps'] / lanes['batch']:,.0f} vehicle-steps/s per thread)")

    cont = child(env, "paper-1", "full", repeat=5)
    rate = cont["steps"] / cont["wall"]
    print(f"[2] paper-1, continuous mode: {rate:,.0f} plant steps/s ({cont['steps']} steps in "
          f"{cont['wall']:.2f} s); goal 1e6: {rate / 1e6:.2f}x of it, {verdict(rate >= 1e6)}")

    with tempfile.TemporaryDirectory() as cache:
        env_fresh = dict(env, NUMBA_CACHE_DIR=cache)
        first = float(subprocess.run([sys.executable, "-c", FIRST], env=env_fresh,
                                     capture_output=True, text=True, check=True).stdout)
        second = float(subprocess.run([sys.executable, "-c", FIRST], env=env_fresh,
                                      capture_output=True, text=True, check=True).stdout)
    print(f"[3] `usbl-homing run paper-1` (figures included) in a fresh environment: "
          f"{first:.1f} s; with the cache: {second:.1f} s (ratio {first / second:.1f}x); goal "
          f"<= 10 s: {verdict(first <= 10)}")

    # A reinstall: the package's source copied to a new path (new files, no __pycache__),
    # twice, with the package's own cache (usbl_homing.core.cache) in an empty directory.
    import usbl_homing
    with tempfile.TemporaryDirectory() as tmp:
        walls = []
        for site in ("first", "second"):
            shutil.copytree(os.path.dirname(usbl_homing.__file__),
                            os.path.join(tmp, site, "usbl_homing"),
                            ignore=shutil.ignore_patterns("__pycache__"))
            env_site = {k: v for k, v in env.items() if k != "NUMBA_CACHE_DIR"}
            env_site.update(PYTHONPATH=os.path.join(tmp, site),
                            USBL_HOMING_CACHE_DIR=os.path.join(tmp, "cache"))
            walls.append(float(subprocess.run([sys.executable, "-c", FIRST], env=env_site,
                                              capture_output=True, text=True,
                                              check=True).stdout))
    print(f"[3b] the same after a reinstall of the same source (a new path, new files): "
          f"{walls[1]:.1f} s, against {walls[0]:.1f} s for the first install")

    log = json.loads(subprocess.run([sys.executable, "-c", LOG, "npz" if args.quick else "csv"],
                                    env=env, capture_output=True, text=True,
                                    check=True).stdout.strip().splitlines()[-1])
    csv_text = (f"run.csv {log['csv_s']:.1f} s ({verdict(log['csv_s'] <= 3)}), "
                if "csv_s" in log else "")
    print(f"[4] a {log['rows']:,}-row log ({log['log_mb']:.0f} MB): {csv_text}run.npz "
          f"{log['npz_s']:.2f} s ({verdict(log['npz_s'] <= 3)}); peak memory of run and "
          f"writes {log['peak_over_log']:.2f}x the log (goal <= 1.2x: "
          f"{verdict(log['peak_over_log'] <= 1.2)})")

    compiled = child(env, "paper-3", 60.0, repeat=5)
    plain = child(dict(env, NUMBA_DISABLE_JIT="1"), "paper-3", 60.0)
    rc, rp = compiled["steps"] / compiled["wall"], plain["steps"] / plain["wall"]
    print(f"[5] paper-3, first 60 s: compiled {rc:,.0f} plant steps/s, uncompiled "
          f"(NUMBA_DISABLE_JIT=1) {rp:,.0f}: {rc / rp:,.0f}x")


if __name__ == "__main__":
    main()
