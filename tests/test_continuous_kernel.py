"""The continuous kernel's machinery (issue 10, continuous mode and first run): views that
own no reference (``_jit.borrowed``), the plant specialisation, the current's segment
search, slicing, and the uncompiled path against the compiled one."""

import dataclasses

import numba
import numpy as np
import pytest
from conftest import uncompiled_json

from usbl_homing.core.jit import borrowed, record
from usbl_homing.model.plant_full import PLANT_FULL
from usbl_homing.engine.runner import loop_config, simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.simulation import (ContinuousConfig, KernelRecords, current_derivatives,
                                    current_pieces, full_or_none, continuous_config,
                                    kernel_records)
from usbl_homing.model.vehicle import VehicleArrays


@numba.njit
def _write_through_view(a, rec):
    """Write through borrowed views of an array and of a record's arrays; return sums read
    back through the views."""
    b = borrowed(a)
    r = borrowed(rec)
    b[0] = 5.0
    r.M[1, 1] = 7.0
    r.lin[2] = -1.0
    return b.sum(), r.M.sum() + r.lin.sum() + r.W + r.B


def test_borrowed_views_share_memory_and_keep_values():
    a = np.arange(4.0)
    veh = load_scenario("paper-1").vehicle.arrays()
    before = (veh.M.sum() - veh.M[1, 1] + 7.0) + (veh.lin.sum() - veh.lin[2] - 1.0)
    s_a, s_rec = _write_through_view(a, veh)
    assert a[0] == 5.0 and s_a == a.sum()  # the view is the array's memory
    assert veh.M[1, 1] == 7.0 and veh.lin[2] == -1.0
    assert s_rec == pytest.approx(before + veh.W + veh.B, rel=0, abs=1e-9)
    assert isinstance(veh, VehicleArrays)


@numba.njit
def _draw_through_view(rng, n):
    r = borrowed(rng)
    out = np.empty(n)
    for i in range(n):
        out[i] = r.standard_normal()
    return out


def test_a_borrowed_generator_draws_from_the_generator_itself():
    """A Generator's view (the lanes' kernel draws each lane's noise through one) gives
    numpy's own stream, and advances the Generator it views."""
    g, ref = np.random.default_rng(5), np.random.default_rng(5)
    np.testing.assert_array_equal(_draw_through_view(g, 25), ref.standard_normal(25))
    assert g.standard_normal() == ref.standard_normal()


@numba.njit
def _read_record(recs):
    r = recs[0]
    return r.M[1, 2] + r.lin[4] + r.W, r.n, r.flag


def test_a_record_holds_copies_read_alike_compiled_and_in_python():
    M, lin = np.arange(9.0).reshape(3, 3), np.linspace(0.0, 1.0, 6)
    recs = record(M=M, lin=lin, W=2.5, n=7, flag=True)
    M[1, 2] = -1.0  # a copy: the record keeps the value it was given
    r = recs[0]
    assert r.M[1, 2] == 5.0 and r.M.shape == (3, 3) and r.lin.shape == (6,)
    assert _read_record(recs) == (5.0 + lin[4] + 2.5, 7, True)
    assert _read_record.py_func(recs) == _read_record(recs)
    with pytest.raises(ValueError, match="'flat'"):
        record(flat=np.zeros(3))


def test_kernel_records_hold_the_loop_config_fields_as_it_is_now():
    """The sampled kernel's records are built from the LoopConfig at each call: a replaced
    field is what they hold."""
    cfg = loop_config(load_scenario("paper-3"))
    cfg = cfg._replace(sensors=cfg.sensors._replace(gate_sigmas=1.25))
    recs = kernel_records(cfg)
    assert recs.sensors[0].gate_sigmas == 1.25
    for name in KernelRecords._fields:
        part, value = getattr(recs, name)[0], getattr(cfg, name)
        for field in part.dtype.names:
            np.testing.assert_array_equal(getattr(part, field), getattr(value, field))


def test_continuous_config_holds_the_loop_config_fields():
    cfg = loop_config(load_scenario("paper-1"))
    cc = continuous_config(cfg)
    assert set(ContinuousConfig._fields) - {"plant_params", "act_model"} <= set(cfg._fields)
    for name in ContinuousConfig._fields:
        if name == "plant_params":
            assert cc.plant_params is cfg.veh_plant.flat
        elif name == "act_model":
            assert cc.act_model == cfg.act.model
        elif name in ("usbl", "gains", "veh_law"):  # records: the fields the fix and law read
            part = getattr(cc, name)[0]
            names = set(getattr(cfg, name)._fields) - ({"flat"} if name == "veh_law" else set())
            assert set(part.dtype.names) == names
            for field in part.dtype.names:
                value = getattr(getattr(cfg, name), field)
                assert np.shape(getattr(part, field)) == np.shape(value)
                np.testing.assert_array_equal(getattr(part, field), value)
        else:
            assert getattr(cc, name) is getattr(cfg, name)
    assert full_or_none(cfg) is None  # the reduced plant: the full one is not compiled
    assert full_or_none(cfg._replace(plant_model=PLANT_FULL)) is cfg.full


def test_current_segment_is_numpys_searchsorted():
    """The bisection picks the segment np.searchsorted(side="right") - 1 picks: at the
    samples (right-continuous), one ulp-ish either side, and at random instants."""
    rng = np.random.default_rng(7)
    for _ in range(60):
        n = int(rng.integers(2, 25))
        tk = np.cumsum(rng.uniform(0.05, 5.0, n))
        table = current_pieces(np.column_stack([tk, rng.normal(size=(n, 3))]), "cubic")
        ts = np.concatenate([tk, np.nextafter(tk, -np.inf), np.nextafter(tk, np.inf),
                             rng.uniform(tk[0], tk[-1], 40)])
        for t in ts[(ts >= tk[0]) & (ts < tk[-1])]:
            k = np.searchsorted(table[:, 0], t, side="right") - 1
            row, tau = table[k], t - table[k, 0]
            c = current_derivatives(float(t), table)[0]
            expect = [row[1 + i] + tau * (row[4 + i] + tau * (row[7 + i] + tau * row[10 + i]))
                      for i in range(3)]
            assert list(c) == expect


def test_slices_do_not_change_a_continuous_run():
    """A continuous run in one slice equals the same run in the runner's slices (the kernel's
    state lives in RunState: the borrowed scratch is rebuilt each call)."""
    from usbl_homing.engine import simulation as S
    from usbl_homing.engine.runner import initial_state

    sc = dataclasses.replace(load_scenario("paper-2"), t_max=40.0)
    cfg = loop_config(sc)
    logs = []
    for slice_steps in (cfg.n_steps + 1, 997):
        st = S.new_run_state(initial_state(sc, cfg), np.array([1.0, 0.0, 0.0, 0.0]))
        log = np.empty((cfg.n_steps // cfg.log_every + 3, S.N_COLUMNS))
        row = 0
        while st.counters[S.C_STATUS] == S.RUNNING:
            row += S.advance_continuous(st, cfg, log[row:], int(st.counters[S.C_STEP])
                                        + slice_steps)
        logs.append((log[:row].copy(), st.X.copy(), st.metrics.copy()))
    for a, b in zip(logs[0], logs[1]):
        assert np.array_equal(a, b)


def test_uncompiled_continuous_run_equals_the_compiled_one():
    """NUMBA_DISABLE_JIT=1 runs the same continuous kernel in plain Python (``borrowed`` is
    the identity there): the same IEEE operations in the same order, the same log."""
    code = ("import dataclasses, json; from usbl_homing.scenario import load_scenario;"
            "from usbl_homing.engine.runner import simulate;"
            "t = simulate(dataclasses.replace(load_scenario('paper-1'), t_max=2.0));"
            "print(json.dumps(t.data.tolist()))")
    plain = np.array(uncompiled_json(code))
    compiled = simulate(dataclasses.replace(load_scenario("paper-1"), t_max=2.0)).data
    assert plain.shape == compiled.shape
    assert np.array_equal(plain, compiled)
