"""The sampled engine: many vehicles (lanes) stepped together in one compiled call.

A batch holds up to LANES runs of one scenario (a campaign's chunk; a single run is a batch
of one). Each lane keeps its own RunState rows, generator, current, plant vehicle, target
and log region; what the runs share (sensors, array, gains, law, periods) is the one
LoopConfig. Per plant step:

1. lanes with something to do at this step (a reply arriving, a ping, a control instant, a
   log row, the end) run it one by one: the same code as on a vehicle
   (``simulation.control_instant``: ``control_step.control_step``, ``ping``, ``deliver``, ``termination``, ``write_row``);
2. the reduced plant of every lane still running takes one RK4 step in a structure-of-arrays
   block (``rk4_lanes``): row r of lane j at ``S[r * LANES + j]``. LANES is a compile-time
   constant, so the loop over lanes compiles to SIMD (4 doubles a vector on AVX2); the full
   plant (plant_full) steps lane by lane.

A lane that ends leaves the block: the last running lane moves into its slot, so the loop
runs over running lanes only. Every lane does exactly the arithmetic a batch of one does, in
the same order (vector and scalar instructions round alike; no fast-math), so run k of a
campaign equals ``usbl-homing run --seed`` bit for bit (tests/test_lanes.py).
"""

from collections import namedtuple

import numpy as np

from ..core.jit import borrowed, njit, njit_simd
from ..core.geometry import renormalize_quat_at
from ..model.plant_full import ACT_FINS, N_SCRATCH, PLANT_FULL, allocate, move_fins, rk4_full_inplace
from ..sensing.sensors import M_EFFORT, M_PATH, M_PEAK
from ..control.step import StepConfig, VehicleState
from ..core.layouts import (ACT_FIN_ANGLES, ACT_FIN_COMMANDS, ACT_LOGGED, ACT_TAU6, L_PENDING,
                            L_RHO_PING, L_T_ARRIVAL, N_STATE, X_LAW, X_VEL)
from .simulation import (A_PATH, C_STATUS, C_STEP, TIME_OUT, RunState, control_instant, current_into, current_step_mean, deliver,
                         keep_alive, log_actuators, ping, termination, write_row)
from ..model.vehicle import N_PARAMS, N_PLANT, plant_rates_at

LANES = 64  # lanes per block: the row stride of the block (a constant: the lane loop is SIMD)

# Rows of a block (each LANES wide): plant state, RK4 stage state and sum, command, current
# (the step's RK4 mean), vehicle parameters (VehicleArrays.flat), position before the step,
# path length and effort (∫τ² dt per channel) so far.
R_X, R_XT, R_ACC, R_TAU, R_VC, R_P = 0, 13, 26, 39, 43, 46
R_OLD = R_P + N_PARAMS
R_PATH = R_OLD + 3
R_EFFORT = R_PATH + 1
N_ROWS = R_EFFORT + 4

Batch = namedtuple("Batch", [
    "S",  # the block (N_ROWS * LANES)
    "k",  # RK4 stage rates (N_PLANT * LANES)
    "slot_lane",  # int64 (LANES): the lane in each slot; slots [0, n) run
    "n_running",  # int64 (1)
    "X", "q_ref", "metrics", "link", "tau", "z", "aux", "counters", "act", "law_state",
    # RunState rows, one per lane
    "target",  # (lanes, 3) NED
    "tables",  # (lanes, rows, 13): each lane's current_pieces, padded with its last row
    "table_rows",  # int64 (lanes)
    "log_at", "log_cap", "log_rows", "log_every",  # int64 (lanes): each lane's log region
])


def new_batch(states, targets, tables, params, log_every, log_cap):
    """A Batch of len(states) <= LANES lanes: RunStates at t0 (simulation.new_run_state),
    targets, current tables (current_pieces), plant parameter vectors
    (VehicleArrays.flat), log decimation and the rows each lane's log may hold."""
    n = len(states)
    if not 1 <= n <= LANES:
        raise ValueError(f"a batch holds 1 to {LANES} runs, got {n}")
    stack = {name: np.ascontiguousarray(np.stack([getattr(st, name) for st in states]))
             for name in RunState._fields}
    longest = max(t.shape[0] for t in tables)
    padded = np.empty((n, longest, 13))
    for i, t in enumerate(tables):
        padded[i, :t.shape[0]] = t
        padded[i, t.shape[0]:] = t[-1]
    S = np.zeros(N_ROWS * LANES)
    rows = S.reshape(N_ROWS, LANES)  # a view: row r, lane j
    rows[R_X:R_X + N_PLANT, :n] = stack["X"][:, :N_PLANT].T
    rows[R_P:R_P + N_PARAMS, :n] = np.stack(params).T
    rows[R_EFFORT:R_EFFORT + 4, :n] = stack["metrics"][:, M_EFFORT:M_EFFORT + 4].T
    rows[R_PATH, :n] = stack["aux"][:, A_PATH]
    cap = np.asarray(log_cap, dtype=np.int64)
    return Batch(S=S, k=np.zeros(N_PLANT * LANES),
                 slot_lane=np.arange(LANES, dtype=np.int64),
                 n_running=np.array([n], dtype=np.int64),
                 target=np.ascontiguousarray(np.stack(targets), dtype=float), tables=padded,
                 table_rows=np.array([t.shape[0] for t in tables], dtype=np.int64),
                 log_at=np.concatenate([[0], np.cumsum(cap)[:-1]]).astype(np.int64),
                 log_cap=cap, log_rows=np.zeros(n, dtype=np.int64),
                 log_every=np.asarray(log_every, dtype=np.int64), **stack)


def lane_state(b, lane):
    """Lane ``lane``'s RunState: views of the batch's rows."""
    return RunState(X=b.X[lane], q_ref=b.q_ref[lane], metrics=b.metrics[lane],
                    link=b.link[lane], tau=b.tau[lane], z=b.z[lane], aux=b.aux[lane],
                    counters=b.counters[lane], act=b.act[lane], law_state=b.law_state[lane])


@njit_simd
def rk4_lanes(S, k, n, dt):
    """One RK4 step of the reduced plant (vehicle.plant_rates_at, eqs. 1-2) for the lanes in
    slots [0, n) of block S, with each lane's command and current held: the arithmetic of
    ``simulation.rk4_plant_inplace``, lane-wise. Rates go to ``k``; every loop over lanes
    reads S and writes one array, so it compiles to SIMD. Not ``rk4.rk4_inplace``: that
    scaffold calls its rate function once per state, and the lane loop must be the
    innermost loop of every stage for the block to vectorise."""
    L = LANES
    for i in range(N_PLANT):
        for j in range(n):
            S[(R_XT + i) * L + j] = S[(R_X + i) * L + j]
            S[(R_ACC + i) * L + j] = 0.0
    for stage in range(4):  # k1 .. k4; acc = k1 + 2 k2 + 2 k3 + k4
        for j in range(n):
            plant_rates_at(S, R_XT * L + j, S, R_TAU * L + j, S, R_VC * L + j, S,
                           R_P * L + j, k, j, L)
        weight = 1.0 if (stage == 0 or stage == 3) else 2.0
        h = 0.5 * dt if stage < 2 else dt
        for i in range(N_PLANT):
            for j in range(n):
                S[(R_ACC + i) * L + j] += weight * k[i * L + j]
                S[(R_XT + i) * L + j] = S[(R_X + i) * L + j] + h * k[i * L + j]
    for i in range(N_PLANT):
        for j in range(n):
            S[(R_X + i) * L + j] += dt / 6.0 * S[(R_ACC + i) * L + j]
    for j in range(n):
        renormalize_quat_at(S, (R_X + 3) * L + j, L)


@njit_simd
def account_lanes(S, n, dt):
    """Path length and effort ∫τ² dt over the step just taken, lane-wise."""
    L = LANES
    for j in range(n):
        d0 = S[R_X * L + j] - S[R_OLD * L + j]
        d1 = S[(R_X + 1) * L + j] - S[(R_OLD + 1) * L + j]
        d2 = S[(R_X + 2) * L + j] - S[(R_OLD + 2) * L + j]
        S[R_PATH * L + j] += np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    for i in range(4):
        for j in range(n):
            tau = S[(R_TAU + i) * L + j]
            S[(R_EFFORT + i) * L + j] += tau * tau * dt


@njit
def _put_back(b, slot, lane):
    """The block's sums of lane ``lane`` (in ``slot``) into its RunState rows."""
    L = LANES
    path = b.S[R_PATH * L + slot]
    b.aux[lane, A_PATH] = path
    b.metrics[lane, M_PATH] = path
    for i in range(4):
        b.metrics[lane, M_EFFORT + i] = b.S[(R_EFFORT + i) * L + slot]
    for i in range(N_PLANT):
        b.X[lane, i] = b.S[(R_X + i) * L + slot]


@njit
def advance_lanes(b, cfg, recs, vehs, rngs, log, step_end):
    """Advance every running lane of batch ``b`` from the batch's step up to ``step_end``
    (or until all have ended): pings, fixes and the law at their instants, the command held
    over the plant steps between, each lane's log rows into its region of ``log``. ``vehs``:
    each lane's plant vehicle as a record (``simulation.records_of`` of VEHICLE_FIELDS, for
    the accelerometer); ``rngs``: a typed list of each lane's numpy Generator; ``recs``:
    ``simulation.kernel_records(cfg)``, the LoopConfig fields that calls pass on, as records.
    A lane has ended when its ``counters[C_STATUS] != RUNNING``."""
    L = LANES
    # The batch and the shared inputs as views that own no reference (``_jit.borrowed``):
    # numba would otherwise count references to every array taken from them or passed on,
    # at every lane's every instant. The caller keeps them alive; the scratch arrays below
    # are the kernel's own.
    b = borrowed(b)
    cfg, recs = borrowed(cfg), borrowed(recs)
    S, k, slot_lane = b.S, b.k, b.slot_lane
    # the batch's arrays, unpacked once
    bX, bq_ref, bmetrics, blink, btau, bz = b.X, b.q_ref, b.metrics, b.link, b.tau, b.z
    baux, bcounters, bact, blaw = b.aux, b.counters, b.act, b.law_state
    targets, tables, table_rows = b.target, b.tables, b.table_rows
    log_at, log_cap, log_rows, log_every = b.log_at, b.log_cap, b.log_rows, b.log_every
    n = b.n_running[0]
    if n == 0:
        return
    step = b.counters[slot_lane[0], C_STEP]
    dt, control_steps, n_steps = cfg.dt, cfg.control_steps, cfg.n_steps
    sensors, usbl, usbl_true = recs.sensors[0], recs.usbl[0], recs.usbl_true[0]
    ping_steps = sensors.ping_steps if sensors.ping_steps > 0 else control_steps
    stop_radius, stop_confirmations = cfg.stop_radius, cfg.stop_confirmations
    full = cfg.plant_model == PLANT_FULL
    fins_on = cfg.act.model == ACT_FINS
    T = control_steps * dt
    current_mode, estimate_rate, law = cfg.current_mode, cfg.estimate_rate, cfg.law
    gains, veh_law, baseline, k_obs = recs.gains[0], recs.veh_law[0], cfg.baseline, cfg.k_obs
    step_cfg = StepConfig(
        current_mode=current_mode, estimate_rate=estimate_rate, law=law, k_obs=k_obs,
        gains=gains, veh_law=veh_law, baseline=baseline, sensors=sensors,
        sound_speed=usbl.sound_speed, vc0=cfg.vc0, free_mode=cfg.free_mode, d20=cfg.d20,
        stop_radius=stop_radius)
    plant_model, act_model, full_arrays, act_arrays = (cfg.plant_model, cfg.act.model, cfg.full,
                                                       cfg.act)
    # the kernel's scratch, used through views that own no reference (``owned`` is kept
    # alive to the end): a local array passed to a call is counted, atomically, each time
    owned = (np.empty((3, 3)), np.empty(usbl_true.receivers.shape[0]), np.empty((5, N_PLANT)),
             np.empty(N_SCRATCH), np.empty(3), np.empty(log_every.shape[0], dtype=np.int64))
    R_m, times, work, scratch, vc, next_log = borrowed(owned)
    # each lane's next log step (step % log_every == 0), kept as a count: no division per
    # lane and step
    for lane in range(log_every.shape[0]):
        next_log[lane] = (step + log_every[lane] - 1) // log_every[lane] * log_every[lane]
    constant_current = True
    for j in range(n):
        lane = slot_lane[j]
        if table_rows[lane] > 1:
            constant_current = False
        else:  # held constant: the block's current rows once
            current_into(0.0, tables[lane, :1], vc)
            for i in range(3):
                S[(R_VC + i) * L + j] = vc[i]
    while True:
        t = step * dt
        at_control = step % control_steps == 0
        common = at_control or step % ping_steps == 0 or step >= n_steps
        j = n - 1
        while j >= 0:  # downwards: a lane that ends takes the last slot's lane (already done)
            lane = slot_lane[j]
            log_now = step == next_log[lane]
            if not (common or log_now or (blink[lane, L_PENDING] > 0.5 and t >= blink[lane, L_T_ARRIVAL])):
                j -= 1
                continue
            link = blink[lane]
            X, metrics, tau, aux = bX[lane], bmetrics[lane], btau[lane], baux[lane]
            for i in range(N_PLANT):
                X[i] = S[(R_X + i) * L + j]
            rng = borrowed(rngs[lane])  # its calls count no references either
            target = targets[lane]
            table = tables[lane, :table_rows[lane]]
            done = False
            status = TIME_OUT
            if link[L_PENDING] > 0.5 and t >= link[L_T_ARRIVAL]:
                deliver(t, X, link[L_RHO_PING], link, metrics, target, sensors, usbl, usbl_true, rng,
                        times)
            if step % ping_steps == 0:
                ping(t, X, link, metrics, target, sensors, usbl, usbl_true, rng, times)
            if at_control:
                vs = VehicleState(x=X[X_LAW:N_STATE], q_ref=bq_ref[lane], tau=tau, z=bz[lane],
                                  aux=aux, counters=bcounters[lane], law_state=blaw[lane])
                V2, rho = control_instant(t, X, vs, link, metrics, table, vehs[lane], rng,
                                          R_m, sensors, T, step_cfg)
                if full:
                    act = bact[lane]
                    allocate(tau, X[X_VEL], act_arrays, act[ACT_TAU6:ACT_TAU6 + 6],
                             act[ACT_FIN_COMMANDS:ACT_LOGGED])
                # the state only matters to the law at its instants: check it there
                done, status = termination(step, t, X, V2, stop_confirmations, n_steps,
                                           bcounters[lane], metrics)
                for i in range(4):
                    S[(R_TAU + i) * L + j] = tau[i]
                    a = abs(tau[i])
                    if a > metrics[M_PEAK + i]:
                        metrics[M_PEAK + i] = a
            if step >= n_steps:
                done = True
            if log_now:
                next_log[lane] += log_every[lane]
            if (log_now or done) and log_rows[lane] < log_cap[lane]:
                st = RunState(X=X, q_ref=bq_ref[lane], metrics=metrics, link=link, tau=tau,
                              z=bz[lane], aux=aux, counters=bcounters[lane],
                              act=bact[lane], law_state=blaw[lane])
                log_actuators(st, plant_model, act_model, full_arrays)
                write_row(log, log_at[lane] + log_rows[lane], t, st, target, table,
                          current_mode)
                log_rows[lane] += 1
            if done:
                _put_back(b, j, lane)
                bcounters[lane, C_STEP] = step
                bcounters[lane, C_STATUS] = status
                n -= 1
                if j != n:  # the last running lane moves into this slot
                    for r in range(N_ROWS):
                        S[r * L + j] = S[r * L + n]
                    slot_lane[j] = slot_lane[n]
                    slot_lane[n] = lane
            j -= 1
        b.n_running[0] = n
        if n == 0:
            break
        # one plant step for every running lane, the command held
        for i in range(3):
            for j in range(n):
                S[(R_OLD + i) * L + j] = S[(R_X + i) * L + j]
        if not constant_current:
            for j in range(n):
                lane = slot_lane[j]
                current_step_mean(t, dt, tables[lane, :table_rows[lane]], vc)
                for i in range(3):
                    S[(R_VC + i) * L + j] = vc[i]
        if full:
            for j in range(n):
                lane = slot_lane[j]
                x = bX[lane, 0:N_PLANT]
                act = bact[lane]
                for i in range(N_PLANT):
                    x[i] = S[(R_X + i) * L + j]
                for i in range(3):
                    vc[i] = S[(R_VC + i) * L + j]
                rk4_full_inplace(x, act[ACT_TAU6:ACT_TAU6 + 6],
                                 act[ACT_FIN_ANGLES:ACT_FIN_COMMANDS], fins_on, dt, full_arrays, vc, work,
                                 scratch)
                if fins_on:
                    move_fins(act[ACT_FIN_ANGLES:ACT_FIN_COMMANDS],
                              act[ACT_FIN_COMMANDS:ACT_LOGGED], dt, act_arrays)
                for i in range(N_PLANT):
                    S[(R_X + i) * L + j] = x[i]
        else:
            rk4_lanes(S, k, n, dt)
        account_lanes(S, n, dt)
        step += 1
        if step >= step_end:  # the slice ends; the next one starts at this step
            for j in range(n):
                _put_back(b, j, slot_lane[j])
                bcounters[slot_lane[j], C_STEP] = step
            break
    keep_alive(owned)
