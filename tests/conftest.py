import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.model.usbl import ReceiverArray

def uncompiled_json(code, timeout=600):
    """Run ``code`` in a fresh interpreter with NUMBA_DISABLE_JIT=1 (numba's own switch: every
    kernel as plain Python) and return what its last printed line holds, as JSON."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


Z_COLUMNS = ["z1", "z2", "z3_x", "z3_y", "z3_z", "z4_x", "z4_y", "z4_z"]


def variant(name, measurement_model=None, radius=None, **changes):
    """A preset with some fields replaced (and the array rebuilt if asked)."""
    sc = load_scenario(name)
    if measurement_model or radius:
        arr = sc.array
        receivers = arr.receivers_m if radius is None else (
            arr.receivers_m * radius / arr.radius_m)
        arr = ReceiverArray(receivers, arr.mount_m, arr.sound_speed_mps,
                            measurement_model or arr.measurement_model)
        changes["array"] = arr
    return dataclasses.replace(sc, **changes)


@pytest.fixture(scope="session")
def paper1():
    return simulate(load_scenario("paper-1"))


@pytest.fixture(scope="session")
def close_range():
    return simulate(load_scenario("close-range"))


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


def user_loop(sc, n_control, fix_every, on_sample=None):
    """A user's own loop at the scenario's control period: the plant by RK4 between
    instants, noise-free USBL fixes every ``fix_every`` instants, HomingController.step.
    ``on_sample(e_true or None, tdoa, range, x)`` sees what each instant measured.
    Returns the commands and the final plant state."""
    from usbl_homing.controller import HomingController, Measurement
    from usbl_homing.rotations import quat_to_rotmat
    from usbl_homing.engine.runner import initial_state, loop_config
    from usbl_homing.engine.simulation import rk4_plant
    from usbl_homing.model.usbl import measure
    cfg = loop_config(sc)
    ctl = HomingController.from_scenario(sc)
    x = initial_state(sc, cfg)[0:13].copy()
    vc = cfg.current_table[0, 1:4]
    taus = []
    for k in range(n_control):
        fix, e = (None, None), None
        if k % fix_every == 0:
            e = quat_to_rotmat(x[3:7]).T @ (sc.target_ned - x[0:3])
            fix = measure(e, cfg.usbl)
        if on_sample is not None:
            on_sample(e, fix[0], fix[1], x.copy())
        cmd = ctl.step(Measurement(fix[0], fix[1], x[7:10], x[10:13], x[3:7], vc),
                       sc.control_period)
        taus.append(cmd.tau)
        for _ in range(sc.control_steps):
            x = rk4_plant(x, cmd.tau, sc.dt, cfg.veh_plant, vc)
    return np.array(taus), x
