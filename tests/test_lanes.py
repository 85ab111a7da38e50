"""The batched engine (lanes.py): every lane of a batch is the run of its own seed, bit for
bit, whatever the other lanes do (end sooner or later, time out, diverge, fail to set up),
and the campaign's run k is ``simulate(sc, seed_k)``."""

import dataclasses

import numpy as np
import pytest
from conftest import uncompiled_json

from usbl_homing.campaigns.campaign import run_batch, run_campaign, run_seed
from usbl_homing.engine.lanes import LANES
from usbl_homing.engine.runner import prepare_run, run_prepared, simulate, simulate_batch
from usbl_homing.scenario import load_scenario, preset_text

import tomllib


def same_run(a, b):
    """Two Trajectories of one run: the same log, final state, metrics and ending."""
    assert a.end == b.end and a.steps == b.steps and a.status_name == b.status_name
    assert a.data.shape == b.data.shape
    np.testing.assert_array_equal(a.data, b.data)
    np.testing.assert_array_equal(a.final_state, b.final_state)
    np.testing.assert_array_equal(a.metrics, b.metrics)


def paper3(t_max):
    return dataclasses.replace(load_scenario("paper-3"), t_max=t_max)


def test_lanes_equal_single_runs_ending_at_different_times():
    # t_max 700 s: some runs believe they arrived (at different steps), others time out
    sc = paper3(700.0)
    seeds = [run_seed(5, k) for k in range(12)]
    every = [10 ** 12, 50] * 6  # lanes with their own log decimation
    batch = simulate_batch(sc, seeds, every)
    ends = {t.end for t in batch}
    assert len(ends) == 2, ends  # both believed-inside and timeouts in one batch
    assert len({t.steps for t in batch}) >= 5  # ending at many different steps
    for seed, k, traj in zip(seeds, every, batch):
        same_run(simulate(sc, seed=seed, log_every=k), traj)


def test_the_accelerometer_reads_each_lanes_own_vehicle():
    """Remark 3's accelerometer reads the lane's plant vehicle (a record per lane), which
    paper-3 draws for each run (+-20 %): every lane equals its run alone."""
    sc = paper3(60.0)
    sc = dataclasses.replace(sc, realism=dataclasses.replace(sc.realism, use_accel=True,
                                                             accel_sigma=0.01))
    seeds = [run_seed(9, k) for k in range(5)]
    batch = simulate_batch(sc, seeds)
    assert len({t.plant_vehicle.M[0, 0] for t in batch}) == len(seeds)  # all different
    for seed, traj in zip(seeds, batch):
        same_run(simulate(sc, seed=seed), traj)
    # the reading matters: without the accelerometer the same seeds run otherwise
    plain = simulate(paper3(60.0), seed=seeds[1])
    assert not np.array_equal(plain.final_state, batch[1].final_state)


def test_more_runs_than_lanes_make_several_batches():
    sc = paper3(30.0)
    seeds = list(range(LANES + 3))
    batch = simulate_batch(sc, seeds)
    assert len(batch) == LANES + 3
    for i in (0, LANES - 1, LANES, LANES + 2):
        same_run(simulate(sc, seed=seeds[i]), batch[i])


def test_a_diverging_lane_leaves_the_others_alone():
    sc = paper3(60.0)
    runs = [prepare_run(sc, s) for s in (1, 2, 3, 4)]
    runs[2].state.X[7] = 1e300  # surge speed: the plant overflows at once
    out = run_prepared(runs)
    assert out[2].status_name == "diverged"
    for i in (0, 1, 3):
        assert out[i].status_name != "diverged"
        same_run(simulate(sc, seed=i + 1), out[i])


def test_invalid_lanes_are_rows_and_the_others_run():
    d = tomllib.loads(preset_text("monte-carlo"))
    d["simulation"]["t_max_s"] = 40.0
    d["random"]["initial_position_ned_m"] = {"uniform": [[490.0, 490.0, 490.0],
                                                         [510.0, 510.0, 510.0]]}
    sc = load_scenario(d)
    items = [(k, run_seed(2, k)) for k in range(12)]
    rows = run_batch(sc, items)
    bad = [r for r, _, _ in rows if r["status"] == "invalid"]
    good = [(r, seed) for (r, _, _), (_, seed) in zip(rows, items) if r["status"] != "invalid"]
    assert bad and good
    for row, seed in good:
        alone = simulate(sc, seed=seed, log_every=10 ** 12)
        assert row["steps"] == alone.steps and row["final_range_m"] == alone.summary()[
            "final_range_m"]


def test_campaign_rows_equal_single_runs():
    sc = paper3(80.0)
    d = tomllib.loads(preset_text("paper-3"))
    d["simulation"]["t_max_s"] = 80.0
    res = run_campaign(d, 10, seed=9, workers=2, progress=False, sample=3)
    for row in res.rows:
        alone = simulate(sc, seed=run_seed(9, row["run"]))
        s = alone.summary()
        assert row["steps"] == alone.steps
        assert row["final_range_m"] == s["final_range_m"]
        assert row["path_length_m"] == s["path_length_m"]
    for k, pos in res.positions.items():  # the kept 1 Hz positions are the run's own
        alone = simulate(sc, seed=run_seed(9, k), log_every=100)
        np.testing.assert_array_equal(pos, alone.columns("t", "x", "y", "z"))


@pytest.mark.parametrize("actuators", ["ideal", "fins"])
def test_full_plant_lanes_equal_single_runs(actuators):
    d = tomllib.loads(preset_text("monte-carlo"))
    d["simulation"]["t_max_s"] = 20.0
    d["plant"] = {"model": "full"}
    d["uncertainty"] = {"fraction": 0.0}
    d.setdefault("actuators", {})["model"] = actuators
    sc = load_scenario(d)
    seeds = [3, 4, 5]
    for seed, traj in zip(seeds, simulate_batch(sc, seeds)):
        same_run(simulate(sc, seed=seed), traj)


def test_uncompiled_engine_runs_and_agrees():
    """NUMBA_DISABLE_JIT=1 (debugging) runs the same engine in plain Python; IEEE arithmetic
    in the same order gives the compiled result."""
    code = ("import dataclasses, json, sys; from usbl_homing.scenario import load_scenario;"
            "from usbl_homing.engine.runner import simulate_batch;"
            "sc = dataclasses.replace(load_scenario('paper-3'), t_max=3.0);"
            "t = simulate_batch(sc, [1, 2]);"
            "print(json.dumps([x.final_state.tolist() for x in t]))")
    plain = np.array(uncompiled_json(code))
    sc = paper3(3.0)
    compiled = np.array([t.final_state for t in simulate_batch(sc, [1, 2])])
    np.testing.assert_allclose(plain, compiled, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("law", ["pure-pursuit", "ilos", "alos"])
def test_baseline_laws_run_in_lanes_as_alone(law):
    d = tomllib.loads(preset_text("monte-carlo"))
    d["simulation"]["t_max_s"] = 60.0
    d["controller"]["law"] = law
    sc = load_scenario(d)
    seeds = [11, 12, 13]
    for seed, traj in zip(seeds, simulate_batch(sc, seeds)):
        same_run(simulate(sc, seed=seed), traj)


def test_set_up_runs_uncompiled_with_the_compiled_arithmetic():
    """The once-per-run set-up runs the compiled functions' plain-Python code
    (runner._plain, so a fresh environment does not compile them): the initial fix equals the
    compiled functions' result bit for bit, over random starts of several scenarios."""
    from usbl_homing.rotations import matTvec, rotmat_from_euler_zyx
    from usbl_homing.engine.runner import _plain
    from usbl_homing.model.usbl import estimate_position, measure

    for name in ("paper-1", "paper-3", "monte-carlo", "current-heavy"):
        sc0 = load_scenario(name)
        for k in range(10):
            p = prepare_run(sc0, run_seed(3, k))
            X = p.state.X
            R0 = rotmat_from_euler_zyx(np.asarray(p.sc.euler0, float))
            np.testing.assert_array_equal(R0, _plain(rotmat_from_euler_zyx)(
                np.asarray(p.sc.euler0, float)))
            e_true = matTvec(R0, p.cfg.target - X[0:3])
            e, _, _ = estimate_position(*measure(e_true, p.cfg.usbl), p.cfg.usbl)
            np.testing.assert_array_equal(e, X[16:19])


def test_set_up_from_many_threads_at_once():
    """Campaign threads set runs up concurrently: the plain versions are built once, whole,
    and every thread's initial state equals the serial one."""
    from concurrent.futures import ThreadPoolExecutor

    import usbl_homing.engine.runner as runner

    sc = load_scenario("monte-carlo")
    seeds = [run_seed(8, k) for k in range(16)]
    serial = [prepare_run(sc, s).state.X for s in seeds]
    runner._PLAIN.clear()
    with ThreadPoolExecutor(max_workers=8) as pool:
        threaded = list(pool.map(lambda s: prepare_run(sc, s).state.X, seeds))
    for a, b in zip(serial, threaded):
        np.testing.assert_array_equal(a, b)
