"""Golden reduced-plant runs, made with main before the full plant was merged (see
tests/test_full_plant.py::test_reduced_plant_is_bit_identical_to_the_golden_runs)."""
import hashlib, json, subprocess, sys
import numpy as np
from usbl_homing.runner import simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.simulation import COLUMNS
out = {"_commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                 text=True).stdout.strip()}
for name, seed in (("paper-1", 0), ("monte-carlo", 3), ("paper-3", 1)):
    tr = simulate(load_scenario(name), seed=seed)
    d = np.ascontiguousarray(tr.data[:, :len(COLUMNS)])
    out[f"{name}/{seed}"] = {"sha256": hashlib.sha256(d.tobytes()).hexdigest(),
        "rows": int(d.shape[0]), "end": int(tr.end), "status": tr.status_name,
        "final_state": [float(x).hex() for x in tr.final_state],
        "metrics": [float(x).hex() for x in tr.metrics], "columns": list(COLUMNS)}
json.dump(out, open(sys.argv[1], "w"), indent=1)
