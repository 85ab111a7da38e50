"""The step API (controller.py): checked inputs, reset, USBL fixes as a vehicle gives them,
actuator limits, and the example own loop against the simulator."""

import dataclasses
import importlib.util
import pathlib

import numpy as np
import pytest

from usbl_homing.controller import (HomingController, Measurement,
                                    direction_from_bearing_elevation)
from usbl_homing.rotations import quat_to_rotmat
from usbl_homing.engine.runner import loop_config, simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.model.usbl import ReceiverArray, estimate_position

from conftest import user_loop, variant

ROOT = pathlib.Path(__file__).resolve().parents[1]


def load_example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


own_loop = load_example("own_loop")


def samples(sc, n, fix_every=1):
    """The sensors' view of a short closed loop (conftest.user_loop at the scenario's control
    period): a list of (true e, TDOA, range, v_r, ω, q, current) per control instant, one fix
    every ``fix_every`` instants (None in between)."""
    vc = loop_config(sc).current_table[0, 1:4]
    out = []
    user_loop(sc, n, fix_every, on_sample=lambda e, delta, rho_a, x: out.append(
        (e, delta, rho_a, x[7:10], x[10:13], x[3:7], vc.copy())))
    return out


def run_tdoa(ctl, seq, period=0.1):
    return np.array([ctl.step(Measurement(d, r, v, w, q, c), period).tau
                     for _, d, r, v, w, q, c in seq])


@pytest.fixture(scope="module")
def close_range_sc():
    return variant("close-range", mode="sampled", control_period=0.1, t_max=20.0)


@pytest.fixture(scope="module")
def close_range_samples(close_range_sc):
    return samples(close_range_sc, 60)


# --- A. checked inputs ------------------------------------------------------------------

GOOD = dict(tdoa_s=None, range_m=None, velocity_water_mps=[1.0, 0.0, 0.0],
            angular_velocity_radps=[0.0, 0.0, 0.01], attitude_quat=[1.0, 0.0, 0.0, 0.0],
            position_body_m=[100.0, 20.0, 5.0])


@pytest.mark.parametrize("field,value", [
    ("velocity_water_mps", [1.0, 0.0]),  # the 2-vector the compiled code once read past
    ("velocity_water_mps", [1.0, 0.0, 0.0, 0.0]),
    ("velocity_water_mps", [[1.0, 0.0, 0.0]]),
    ("velocity_water_mps", [np.nan, 0.0, 0.0]),
    ("velocity_water_mps", "fast"),
    ("angular_velocity_radps", [0.0, np.inf, 0.0]),
    ("angular_velocity_radps", [0.0]),
    ("attitude_quat", [1.0, 0.0, 0.0]),
    ("attitude_quat", [2.0, 0.0, 0.0, 0.0]),  # not unit
    ("attitude_quat", [0.0, 0.0, 0.0, 0.0]),
    ("current_ned_mps", [0.0, 1.0]),
    ("current_ned_mps", [0.0, -np.inf, 0.0]),
    ("position_body_m", [0.0, 0.0, 0.0]),
    ("position_body_m", [1.0, 2.0]),
])
def test_measurement_refuses_bad_vectors_naming_them(field, value):
    with pytest.raises(ValueError, match=f"^{field}:"):
        Measurement(**{**GOOD, field: value})


@pytest.mark.parametrize("rng_value", [0.0, -5.0, np.nan, np.inf])
def test_range_must_be_positive_and_finite(rng_value):
    with pytest.raises(ValueError, match="^range_m:"):
        Measurement(**{**GOOD, "position_body_m": None, "tdoa_s": np.zeros(136),
                       "range_m": rng_value})
    with pytest.raises(ValueError, match="^range_m:"):
        Measurement.from_bearing_elevation(0.1, 0.0, rng_value, [1, 0, 0], [0, 0, 0],
                                           [1, 0, 0, 0], mount_position_m=[0, 0, 0])


def test_tdoa_of_the_wrong_length_is_refused_by_the_controller():
    ctl = HomingController.from_scenario(load_scenario("paper-1"))  # 17 receivers: 136 TDOA
    for n in (135, 137, 2):
        m = Measurement(np.full(n, 1e-5), 100.0, [1, 0, 0], [0, 0, 0], [1, 0, 0, 0])
        with pytest.raises(ValueError, match="^tdoa_s: must hold 136"):
            ctl.step(m, 0.1)
    assert ctl.observer_state is None and ctl.d2 is None  # nothing stored


@pytest.mark.parametrize("dt", [0.0, -0.1, np.nan, np.inf, "0.1s", None])
def test_bad_dt_is_refused_and_does_not_poison_later_commands(close_range_sc,
                                                              close_range_samples, dt):
    seq = close_range_samples
    clean = run_tdoa(HomingController.from_scenario(close_range_sc), seq)
    ctl = HomingController.from_scenario(close_range_sc)
    taus = []
    for k, (_, d, r, v, w, q, c) in enumerate(seq):
        m = Measurement(d, r, v, w, q, c)
        if k in (0, 30):  # a bad dt before the first sample and in the middle
            with pytest.raises(ValueError, match="^dt:"):
                ctl.step(m, dt)
        taus.append(ctl.step(m, 0.1).tau)
    np.testing.assert_array_equal(np.array(taus), clean)


def test_a_refused_sample_changes_no_state(close_range_sc, close_range_samples):
    sc = dataclasses.replace(close_range_sc, current_mode="known")
    seq = close_range_samples
    clean = run_tdoa(HomingController.from_scenario(sc), seq)
    ctl = HomingController.from_scenario(sc)
    taus = []
    for k, (_, d, r, v, w, q, c) in enumerate(seq):
        if k in (0, 20):  # known mode without the current: refused
            with pytest.raises(ValueError, match="^current_ned_mps: required"):
                ctl.step(Measurement(d, r, v, w, q), 0.1)
        taus.append(ctl.step(Measurement(d, r, v, w, q, c), 0.1).tau)
    np.testing.assert_array_equal(np.array(taus), clean)


def test_the_first_sample_needs_a_fix():
    ctl = HomingController.from_scenario(load_scenario("paper-1"))
    with pytest.raises(ValueError, match="^measurement: the first sample"):
        ctl.step(Measurement.from_fix(None, [1, 0, 0], [0, 0, 0], [1, 0, 0, 0]), 0.1)


def test_reset_returns_to_the_initial_state(close_range_sc):
    seq = samples(close_range_sc, 40, fix_every=5)  # with predictions between fixes
    ctl = HomingController.from_scenario(dataclasses.replace(close_range_sc,
                                                             current_mode="observer"))
    first = run_tdoa(ctl, seq)
    assert ctl.observer_state is not None
    ctl.reset()
    assert ctl.observer_state is None and ctl.d2 is None
    np.testing.assert_array_equal(np.array(ctl.q_ref), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(run_tdoa(ctl, seq), first)


# --- B. fixes as a vehicle gives them -------------------------------------------------------

def test_from_fix_gives_identical_commands_to_the_tdoa_form(close_range_sc,
                                                             close_range_samples):
    """The same fix, once as TDOA + range and once as the position e that eq. (24) makes of
    them: the commands are bit-identical (z, V2 and the observer too)."""
    sc = dataclasses.replace(close_range_sc, current_mode="observer")
    usbl = sc.array.arrays()
    a, b = HomingController.from_scenario(sc), HomingController.from_scenario(sc)
    for _, d, r, v, w, q, c in close_range_samples:
        ca = a.step(Measurement(d, r, v, w, q, c), 0.1)
        e = estimate_position(d, r, usbl)[0]
        cb = b.step(Measurement.from_fix(e, v, w, q), 0.1)
        np.testing.assert_array_equal(ca.tau, cb.tau)
        np.testing.assert_array_equal(ca.z, cb.z)
        assert ca.V2 == cb.V2
    np.testing.assert_array_equal(a.observer_state, b.observer_state)


def test_bearing_elevation_with_a_lever_arm_and_ned_fix_give_the_fix(close_range_sc,
                                                                     close_range_samples):
    """An array on the nose (2.5 m lever arm): bearing/elevation/range about its centre, and
    the NED positions of transponder and vehicle, both rebuild the body-frame fix e (to
    rounding) and so give its commands."""
    mount = np.array([2.5, 0.3, -0.2])
    arr = ReceiverArray(close_range_sc.array.receivers_m, mount)
    sc = dataclasses.replace(close_range_sc, array=arr)
    ref = HomingController.from_scenario(sc)
    by_angles = HomingController.from_scenario(sc)
    by_ned = HomingController.from_scenario(sc)
    p_vehicle = np.array([10.0, -4.0, 30.0])
    for e, _, _, v, w, q, c in close_range_samples:
        e_a = e - mount  # what the array itself sees
        rho_a = np.linalg.norm(e_a)
        bearing, elevation = np.arctan2(e_a[1], e_a[0]), np.arcsin(e_a[2] / rho_a)
        np.testing.assert_allclose(direction_from_bearing_elevation(bearing, elevation),
                                   e_a / rho_a, rtol=0, atol=1e-15)
        m1 = by_angles.measurement_from_bearing_elevation(bearing, elevation, rho_a, v, w, q)
        np.testing.assert_allclose(m1.position_body_m, e, rtol=1e-13)
        m2 = Measurement.from_ned_fix(p_vehicle + quat_to_rotmat(q) @ e, p_vehicle, v, w, q)
        np.testing.assert_allclose(m2.position_body_m, e, rtol=1e-12)
        t0 = ref.step(Measurement.from_fix(e, v, w, q), 0.1).tau
        np.testing.assert_allclose(by_angles.step(m1, 0.1).tau, t0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(by_ned.step(m2, 0.1).tau, t0, rtol=1e-9, atol=1e-9)


def test_bearing_convention_on_the_axes():
    np.testing.assert_allclose(direction_from_bearing_elevation(np.pi / 2, 0.0), [0, 1, 0],
                               atol=1e-16)  # starboard
    np.testing.assert_allclose(direction_from_bearing_elevation(0.0, np.pi / 2), [0, 0, 1],
                               atol=1e-16)  # below (FRD z down)
    with pytest.raises(ValueError, match="^elevation_rad:"):
        direction_from_bearing_elevation(0.0, 2.0)
    with pytest.raises(ValueError, match="^mount_position_m:"):
        Measurement.from_bearing_elevation(0, 0, 10, [1, 0, 0], [0, 0, 0], [1, 0, 0, 0],
                                           mount_position_m=[0, 0])


def test_actuator_limits_clip_and_say_which(close_range_samples, close_range_sc):
    free = HomingController.from_scenario(close_range_sc)
    lim_f, lim_t = 50.0, np.array([1e9, 200.0, 100.0])
    ctl = HomingController(close_range_sc.gains, close_range_sc.law_vehicle,
                           close_range_sc.array, max_force_N=lim_f, max_torque_Nm=lim_t)
    limits = np.concatenate([[lim_f], lim_t])
    seen = np.zeros(4, bool)
    for _, d, r, v, w, q, c in close_range_samples[:1]:
        a = free.step(Measurement(d, r, v, w, q), 0.1)
        b = ctl.step(Measurement(d, r, v, w, q), 0.1)
        np.testing.assert_array_equal(b.tau_law, a.tau)
        np.testing.assert_array_equal(b.tau, np.clip(a.tau, -limits, limits))
        np.testing.assert_array_equal(b.clipped, np.abs(a.tau) > limits)
        seen |= np.array(b.clipped)
    assert seen[0] and not seen[1]  # τ_u of the start (≈ 3e3 N) is clipped, τ_p is not
    with pytest.raises(ValueError, match="^max_torque_Nm:"):
        HomingController(close_range_sc.gains, close_range_sc.law_vehicle,
                         close_range_sc.array, max_torque_Nm=[1.0, -1.0, 1.0])


def test_limits_from_the_scenario_reproduce_the_simulators_saturation():
    """paper-1 sampled with [actuators] saturation: the step API's clipped commands are the
    simulator's, which clips inside its compiled loop (sensors.saturate_inplace)."""
    base = own_loop.sampled(load_scenario("paper-1"))
    sc = dataclasses.replace(base, t_max=30.0, log_every=base.control_steps,
                             realism=dataclasses.replace(base.realism, saturation=True))
    traj = simulate(sc)
    log, _ = own_loop.own_loop(sc)
    taus = traj.columns("tau_u", "tau_p", "tau_q", "tau_r")
    limits = np.concatenate([[sc.vehicle.max_force_N], sc.vehicle.max_torque_Nm])
    assert np.any(np.isclose(np.abs(taus), limits, rtol=0, atol=1e-9))  # it did saturate
    np.testing.assert_allclose(log[:, 14:18], taus, rtol=1e-9, atol=1e-9)


def test_own_loop_example_equals_the_simulators_sampled_run():
    """examples/own_loop.py on noise-free paper-1 at 10 Hz: every control instant's state,
    command and range equal the simulator's sampled mode (logged at every instant) to
    ~1e-9. (The example's fix is the true e; the simulator's, e estimated from plane-wave
    TDOA by eq. (4), equal to rounding: the array sits at the body origin.)"""
    base = own_loop.sampled(load_scenario("paper-1"))
    sc = dataclasses.replace(base, log_every=base.control_steps)
    traj = simulate(sc)
    log, arrived = own_loop.own_loop(sc)
    assert arrived and traj.reached
    assert log.shape[0] == traj.data.shape[0] == 4583  # t = 0 ... 458.2 s
    names = own_loop.LOG_COLUMNS[:-1]
    sim = traj.columns(*names)
    scale = np.maximum(np.abs(sim).max(axis=0), 1.0)
    err = np.abs(log[:, :len(names)] - sim) / scale
    assert err.max() < 1e-9, dict(zip(names, err.max(axis=0)))


def test_own_loop_with_sparse_fixes_matches_simulator_ping_period():
    base = own_loop.sampled(load_scenario("paper-1"))
    sc = dataclasses.replace(base, t_max=40.0, log_every=base.control_steps,
                             realism=dataclasses.replace(base.realism, ping_period=1.0))
    traj = simulate(sc)
    log, _ = own_loop.own_loop(sc, fix_every=10)
    assert log[:, -1].sum() == traj.summary()["usbl_fixes"]["used"] == 41
    np.testing.assert_allclose(log[:, 14:19], traj.columns("tau_u", "tau_p", "tau_q", "tau_r",
                                                           "rho"), rtol=1e-9, atol=1e-8)


def test_to_pandas_has_every_column_and_names_the_extra_when_pandas_is_missing(monkeypatch):
    pd = pytest.importorskip("pandas")
    from usbl_homing.engine.simulation import COLUMNS

    sc = dataclasses.replace(load_scenario("paper-1"), t_max=5.0)
    traj = simulate(sc)
    df = traj.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == list(COLUMNS)
    np.testing.assert_array_equal(df.to_numpy(), traj.data)
    assert df.index.name == "t" and df.loc[2.0, "rho"] == traj["rho"][20]
    monkeypatch.setitem(__import__("sys").modules, "pandas", None)  # as if not installed
    with pytest.raises(ImportError, match=r"usbl-homing\[pandas\]"):
        traj.to_pandas()


def test_derivative_and_the_standalone_observer_check_their_inputs():
    from usbl_homing.controller import CurrentObserver

    ctl = HomingController.from_scenario(load_scenario("paper-1"))
    with pytest.raises(ValueError, match="^velocity_water_mps:"):
        ctl.derivative(Measurement(**{**GOOD, "velocity_water_mps": [1.0, 0.0]}))
    obs = CurrentObserver()
    for args, field in (([[1, 0], [1, 0, 0], [0, 0, 0], 0.1], "e"),
                        ([[1, 0, 0], [1, 0, np.nan], [0, 0, 0], 0.1], "v_r"),
                        ([[1, 0, 0], [1, 0, 0], [0, 0, 0, 0], 0.1], "omega"),
                        ([[1, 0, 0], [1, 0, 0], [0, 0, 0], 0.0], "dt")):
        with pytest.raises(ValueError, match=f"^{field}:"):
            obs.step(*args)
    assert obs.state is None


def test_own_loop_follows_the_stop_confirmations_rule():
    """simulation.stop_confirmations = 3: the example stops where the simulator does, two
    control instants after the first one inside (the noise-free range only decreases)."""
    base = own_loop.sampled(load_scenario("paper-1"))
    sc = dataclasses.replace(base, log_every=base.control_steps, stop_confirmations=3)
    traj = simulate(sc)
    log, arrived = own_loop.own_loop(sc)
    assert arrived and len(log) == traj.data.shape[0] == 4583 + 2
    np.testing.assert_allclose(log[-1, 1:4], traj.columns("x", "y", "z")[-1], rtol=1e-9)
