"""Golden reduced-plant runs (see tests/test_full_plant.py::
test_reduced_plant_agrees_with_the_golden_runs). ``python make_golden_reduced.py OUT``
makes all three with the checked-out commit (``_commit``); ``python make_golden_reduced.py
OUT name/seed ... --why TEXT`` remakes only those in the existing OUT, each with its own
``commit`` and ``why``. paper-1/0 was made with main before the full plant was merged;
monte-carlo/3 and paper-3/1 were remade when the sampled law's state (d20, ê(0)) began to
start from the first noisy fix instead of the true state."""
import hashlib, json, subprocess, sys
import numpy as np
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.simulation import COLUMNS
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                        text=True).stdout.strip()
args = sys.argv[1:]
why = None
if "--why" in args:
    i = args.index("--why")
    why = args[i + 1]
    del args[i:i + 2]
path, keys = args[0], args[1:]
if keys:
    out = json.load(open(path))
else:
    out = {"_commit": commit}
    keys = ["paper-1/0", "monte-carlo/3", "paper-3/1"]
for key in keys:
    name, seed = key.split("/")
    tr = simulate(load_scenario(name), seed=int(seed))
    d = np.ascontiguousarray(tr.data[:, :len(COLUMNS)])
    out[key] = {"sha256": hashlib.sha256(d.tobytes()).hexdigest(),
        "rows": int(d.shape[0]), "end": int(tr.end), "status": tr.status_name,
        "final_state": [float(x).hex() for x in tr.final_state],
        "metrics": [float(x).hex() for x in tr.metrics], "columns": list(COLUMNS)}
    if why:
        out[key].update(commit=commit, why=why)
json.dump(out, open(path, "w"), indent=1)
