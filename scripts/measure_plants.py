"""The measurements of docs/vehicles.md, "What the full plant changes": the paper's law on the
monte-carlo preset with a chosen vehicle, plant and actuators, seeds 0..runs-1.

    PYTHONPATH=src python scripts/measure_plants.py npsauv2 full fins --runs 100
    PYTHONPATH=src python scripts/measure_plants.py remus100 reduced ideal --fraction 0.2 \
        --set '{"simulation": {"stop_confirmations": 10}}'

Prints one JSON line: verdict counts, believed arrival time, time to reach (arrived runs),
saturation time (any channel and per channel), time with a fin at its limit, wall time.
"""

import argparse
import json
import time
import tomllib

import numpy as np

from usbl_homing.model.plant_full import FIN_NAMES
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import load_scenario, preset_text


def scenario(vehicle, plant, actuators, fraction, changes):
    data = tomllib.loads(preset_text("monte-carlo"))
    data["vehicle"] = {"preset": vehicle}
    data["plant"] = {"model": plant}
    data["actuators"]["model"] = actuators
    data["uncertainty"] = {"fraction": fraction}
    for section, table in changes.items():
        data.setdefault(section, {}).update(table)
    return load_scenario(data, name="monte-carlo")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vehicle", choices=("npsauv2", "remus100"))
    ap.add_argument("plant", choices=("reduced", "full"))
    ap.add_argument("actuators", choices=("ideal", "fins"))
    ap.add_argument("--fraction", type=float, default=0.0, help="uncertainty.fraction")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--set", default="{}", help="JSON of extra scenario tables")
    a = ap.parse_args()
    sc = scenario(a.vehicle, a.plant, a.actuators, a.fraction, json.loads(a.set))
    fins_on = a.plant == "full" and a.actuators == "fins"
    rows, start = [], time.perf_counter()
    for seed in range(a.runs):
        tr = simulate(sc, seed=seed)
        s = tr.summary()
        fin_s = 0.0
        if fins_on:
            lim = sc.plant.fin_max_angle or sc.plant.full.fin_max_angle
            fins = np.abs(tr.columns(*FIN_NAMES)[:, [0, 1, 3]])
            fin_s = float(np.any(fins >= lim - 1e-9, axis=1).sum() * sc.dt * sc.log_every)
        rows.append(dict(status=s["status"], believed=s["believed_arrival_s"],
                         reach=s["time_to_reach_s"], sat=s["saturation_time_s"], fin=fin_s))

    def mean(values):
        values = [v for v in values if v is not None]
        return float(np.mean(values)) if values else None
    print(json.dumps(dict(
        vehicle=a.vehicle, plant=a.plant, actuators=a.actuators, fraction=a.fraction,
        runs=a.runs, set=json.loads(a.set),
        status={k: sum(r["status"] == k for r in rows)
                for k in ("arrived", "stopped-short", "timeout", "diverged")},
        believed_arrival_s=mean(r["believed"] for r in rows),
        time_to_reach_s=mean(r["reach"] for r in rows),
        saturation_any_s=mean(r["sat"]["any"] for r in rows),
        saturation_s={c: mean(r["sat"][c] for r in rows)
                      for c in ("tau_u", "tau_p", "tau_q", "tau_r")},
        fin_at_limit_s=mean(r["fin"] for r in rows),
        wall_s=time.perf_counter() - start)))


if __name__ == "__main__":
    main()
