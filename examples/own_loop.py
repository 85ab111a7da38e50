"""Close the loop yourself: the project's plant (RK4 of eqs. 2/17) and the step API.

This is what a user's own simulator, or a vehicle's control node, does with the controller:
every control period it reads the sensors, builds a ``Measurement`` (here from a USBL
position fix, as a real USBL outputs it), asks ``HomingController.step`` for τ and holds it
over the period. The plant is the simulator's own (``simulation.rk4_plant_inplace``), so in
noise-free sampled mode this loop gives the simulator's sampled run (tests/test_step_api.py).

    PYTHONPATH=src python examples/own_loop.py [SCENARIO] [--fix-every K] [--out FILE.csv]

SCENARIO (default paper-1) is run in sampled mode at its control period (0.1 s if it sets
none); the plant's sensors are ideal (the true state), the USBL fix is the true transponder
position in the body frame, every K control periods (none in between: the law predicts).
"""

import argparse
import dataclasses

import numpy as np

from usbl_homing.controller import HomingController, Measurement
from usbl_homing.rotations import quat_to_rotmat
from usbl_homing.engine.runner import initial_state, loop_config
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.simulation import current_derivatives, current_step_mean, rk4_plant_inplace
from usbl_homing.model.vehicle import N_PLANT

LOG_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "ur", "vr", "wr", "p", "q", "r",
               "tau_u", "tau_p", "tau_q", "tau_r", "rho", "fix")


def own_loop(sc, fix_every=1):
    """Run scenario ``sc`` (sampled mode) with the step API. Returns (log, arrived): one row
    of LOG_COLUMNS per control instant (the state the sensors read, the command, the range
    the law used, 1 if a fix came), and whether the law's range fell below the stop radius
    (at ``simulation.stop_confirmations`` consecutive instants) before t_max."""
    cfg = loop_config(sc)
    controller = HomingController.from_scenario(sc)
    x = initial_state(sc, cfg)[0:N_PLANT].copy()  # the plant: p, q, v_r, ω
    n_sub = sc.control_steps  # plant steps per control period
    dt, period = sc.dt, sc.control_steps * sc.dt
    target = np.asarray(sc.target_ned, float)
    work = np.empty((5, N_PLANT))
    current = np.empty(3)
    rows = []
    step, k, inside = 0, 0, 0
    while True:
        t = step * dt
        fix = None
        if k % fix_every == 0:  # the USBL's position fix, body frame about the body origin
            fix = quat_to_rotmat(x[3:7]).T @ (target - x[0:3])
        told = {}  # a law told the current gets it with its rates (NED)
        if sc.current_mode == "known":
            c, c_dot, c_ddot = current_derivatives(t, cfg.current_table)
            told = dict(current_ned_mps=c, current_rate_ned_mps2=c_dot,
                        current_accel_ned_mps3=c_ddot)
        m = Measurement.from_fix(fix, x[7:10], x[10:13], x[3:7], **told)
        cmd = controller.step(m, period)
        rows.append(np.concatenate([[t], x, cmd.tau, [cmd.range_m, fix is not None]]))
        # the simulator's stop rule: the law's range inside the stop radius at
        # stop_confirmations consecutive instants
        inside = inside + 1 if cmd.range_m < sc.stop_radius else 0
        if inside >= sc.stop_confirmations:
            return np.array(rows), True
        if step >= cfg.n_steps:
            return np.array(rows), False
        for _ in range(n_sub):  # zero-order hold of τ over the period
            current_step_mean(step * dt, dt, cfg.current_table, current)  # RK4's mean
            rk4_plant_inplace(x, cmd.tau, dt, cfg.veh_plant, current, work)
            step += 1
        k += 1


def sampled(sc, control_period=0.1):
    """``sc`` in sampled mode (its own control period if it already is sampled)."""
    if sc.mode == "sampled":
        return sc
    return dataclasses.replace(sc, mode="sampled", control_period=control_period)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", default="paper-1")
    p.add_argument("--fix-every", type=int, default=1, help="control periods per USBL fix")
    p.add_argument("--out", default=None, help="write the log as CSV")
    args = p.parse_args(argv)
    if args.fix_every < 1:
        p.error(f"--fix-every: must be a whole number >= 1, got {args.fix_every}")
    sc = sampled(load_scenario(args.scenario))
    log, arrived = own_loop(sc, args.fix_every)
    state = "arrived" if arrived else "did not arrive"
    print(f"{sc.name}: {state} at t = {log[-1, 0]:.2f} s, range {log[-1, -2]:.3f} m "
          f"(stop radius {sc.stop_radius:.3f} m), {len(log)} control periods")
    if args.out:
        np.savetxt(args.out, log, delimiter=",", header=",".join(LOG_COLUMNS), comments="")


if __name__ == "__main__":
    main()
