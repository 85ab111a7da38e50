import hashlib, json, sys, time
import numpy as np
from usbl_homing.runner import simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.simulation import COLUMNS
N0 = 43  # the columns that existed when the golden run was made
out = {}
for name, seed in (("paper-1", 0), ("monte-carlo", 3), ("paper-3", 1)):
    t = time.time()
    tr = simulate(load_scenario(name), seed=seed)
    d = np.ascontiguousarray(tr.data[:, :N0])
    out[f"{name}/{seed}"] = {"sha256": hashlib.sha256(d.tobytes()).hexdigest(),
        "rows": int(d.shape[0]), "status": int(tr.status),
        "final_state": [float(x).hex() for x in tr.final_state],
        "metrics": [float(x).hex() for x in tr.metrics],
        "columns": list(COLUMNS[:N0])}
    print(name, seed, tr.status, d.shape, time.time() - t, file=sys.stderr)
json.dump(out, open("tests/data/golden_reduced.json", "w"), indent=1)
