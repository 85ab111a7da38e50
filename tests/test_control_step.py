"""One control step: the simulator, the step API and the Gymnasium policy fly the same code,
with one stop rule (fresh fixes only) and one verdict; and the step API follows the paper's
closed-loop error dynamics (Appendix E) on a plant written here, independently of the
simulator."""

import dataclasses
import tomllib

import numpy as np
import pytest

from usbl_homing.controller import HomingController, Measurement
from usbl_homing.control.step import stop_count
from usbl_homing.engine.runner import STATUSES, simulate, verdict
from usbl_homing.scenario import load_scenario, preset_text
from usbl_homing.engine.simulation import BELIEVED_INSIDE, NOT_FINITE, RUNNING, TIME_OUT


def user_vehicle_confirm10():
    """The README's quick start (REMUS 100, neutral ballast, k1 = 0.1) with
    stop_confirmations = 10 and a fix every 0.5 s (5 control periods): instants without a
    fix must not count toward the stop rule."""
    data = tomllib.loads(preset_text("monte-carlo"))
    data["name"] = "user-remus-confirm10"
    data["vehicle"] = {"preset": "remus100", "ballast": "neutral"}
    data["controller"]["k1"] = 0.1
    data["simulation"]["stop_confirmations"] = 10
    data["usbl"]["ping_period_s"] = 0.5
    return load_scenario(data)


CASES = [("paper-3", 1), ("monte-carlo", 0), ("monte-carlo", 1), ("monte-carlo", 2),
         ("user", 0), ("user", 1)]


@pytest.mark.parametrize("name,seed", CASES)
def test_the_gym_policy_and_run_seed_end_alike(name, seed):
    """Seeded numbers, one machine: ``HomingEnv`` driven by ``LawPolicy`` and ``simulate``
    (what ``usbl-homing run --seed`` runs) on one scenario and seed end with the same
    status, within one control period of each other (the issue's case: a user vehicle
    with stop_confirmations = 10 arrived in the simulator and timed out in the env)."""
    pytest.importorskip("gymnasium")
    from usbl_homing.gym import HomingEnv, LawPolicy
    sc = user_vehicle_confirm10() if name == "user" else load_scenario(name)
    traj = simulate(sc, seed=seed)
    env = HomingEnv(sc)
    policy = LawPolicy(env)
    obs, info = env.reset(seed=seed)
    policy.reset()
    while True:
        obs, _, term, trunc, info = env.step(policy(obs))
        if term or trunc:
            break
    period = sc.control_period
    assert info["status"] == traj.status_name
    assert abs(info["t"] - traj["t"][-1]) <= period + 1e-9


def test_the_stop_rule_counts_fresh_fixes_only():
    """Closed form of the rule: +1 for a fresh fix inside, reset by a fresh fix outside,
    unchanged without a fix (whatever the prediction says)."""
    seq = [(True, 3.0), (False, 99.0), (True, 3.9), (True, 5.0), (False, 1.0), (True, 1.0)]
    count, counts = 0, []
    for fresh, rho in seq:
        count = stop_count(count, fresh, rho, 4.0)
        counts.append(count)
    assert counts == [1, 1, 2, 0, 0, 1]


def test_one_verdict_for_every_ending():
    assert [verdict(e, 1.0, 4.0) for e in (RUNNING, NOT_FINITE, TIME_OUT, BELIEVED_INSIDE)] \
        == ["interrupted", "diverged", "timeout", "arrived"]
    assert verdict(BELIEVED_INSIDE, 4.5, 4.0) == "stopped-short"
    assert set(verdict(e, r, 4.0) for e in (RUNNING, NOT_FINITE, TIME_OUT, BELIEVED_INSIDE)
               for r in (1.0, 9.0)) == set(STATUSES)


def test_the_step_api_counts_the_stop_rule_on_fixes():
    """HomingController's stop rule (set by from_scenario): a sample without a fix leaves
    the count as it is, even when the prediction is inside the stop radius."""
    sc = dataclasses.replace(load_scenario("paper-1"), stop_confirmations=2)
    ctl = HomingController.from_scenario(sc)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    inside = np.array([0.5 * sc.stop_radius, 0.0, 0.0])
    m_fix = Measurement.from_fix(inside, [1.0, 0, 0], [0, 0, 0], q)
    m_none = Measurement.from_fix(None, [1.0, 0, 0], [0, 0, 0], q)
    counts = [ctl.step(m, 0.1).stop_count for m in (m_fix, m_none, m_none, m_fix)]
    assert counts == [1, 1, 1, 2] and ctl.believes_arrived


# -- the step API against the paper (Appendix E) on an independent plant -------------------
def plant_rate(x, tau, veh):
    """Eqs. (1)-(2) written out here with numpy (no package code): ṗ = R v, q̇ = ½ q ⊗ [0, ω],
    M v̇ = -S(ω)Mv - D_v v - g_v + [τ_u, 0, 0], J ω̇ = -S(v)Mv - S(ω)Jω - D_ω ω - g_ω + u_ω."""
    q, v, w = x[3:7], x[7:10], x[10:13]
    qw, qx, qy, qz = q
    R = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                  [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
                  [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])
    lin, quad = veh.linear_damping, veh.quadratic_damping
    down = R[2, :]  # Rᵀ [0, 0, 1]
    g_v = (veh.buoyancy_N - veh.weight_N) * down
    g_w = np.cross(veh.r_B, veh.buoyancy_N * down)
    f = -np.cross(w, veh.M @ v) - (lin[:3] + quad[:3] * np.abs(v)) * v - g_v
    f[0] += tau[0]
    m = (-np.cross(v, veh.M @ v) - np.cross(w, veh.J @ w) - (lin[3:] + quad[3:] * np.abs(w)) * w
         - g_w + tau[1:4])
    dq = 0.5 * np.array([-qx * w[0] - qy * w[1] - qz * w[2], qw * w[0] + qy * w[2] - qz * w[1],
                         qw * w[1] - qx * w[2] + qz * w[0], qw * w[2] + qx * w[1] - qy * w[0]])
    return np.concatenate([R @ v, dq, np.linalg.solve(veh.M, f), np.linalg.solve(veh.J, m)]), R


def appendix_e(z, k1, K2, K3):
    """The closed-loop error system of Appendix E, written here: ż1 = -k1 z1,
    ż2 = ½ z3ᵀ a, ż3 = -½ [(z2 + 1) a + a × z3], ż4 = z3 - K3 z4, with a = K2 z3 + z4."""
    z1, z2, z3, z4 = z[0], z[1], z[2:5], z[5:8]
    a = K2 @ z3 + z4
    return np.concatenate([[-k1 * z1], [0.5 * z3 @ a], -0.5 * ((z2 + 1.0) * a + np.cross(a, z3)),
                           z3 - K3 @ z4])


def test_the_step_api_driving_an_independent_plant_follows_appendix_e():
    """HomingController.derivative (the step API's continuous-time form) driving an RK4 of
    the reduced plant (2) written in this test, with the controller's d2 integrated with
    it: the error variables z(t) it reports follow Appendix E's error dynamics, integrated
    on their own from z(0), to 1e-6 over 60 s (paper-1: no current, noise-free fixes)."""
    sc = load_scenario("paper-1")
    veh, g = sc.law_vehicle, sc.gains
    ctl = HomingController.from_scenario(sc)
    target = np.asarray(sc.target_ned, float)

    def closed_loop(y):
        x = y[0:13]
        ctl.d2 = y[13:16]
        _, R = plant_rate(x, np.zeros(4), veh)
        e = R.T @ (target - x[0:3])
        q = x[3:7] / np.linalg.norm(x[3:7])
        cmd, dstate = ctl.derivative(Measurement.from_fix(e, x[7:10], x[10:13], q))
        dx, _ = plant_rate(x, cmd.tau, veh)
        return np.concatenate([dx, dstate[0:3]]), cmd.z

    from usbl_homing.engine.runner import initial_state
    x0 = initial_state(sc)[0:13]
    first = Measurement.from_fix(
        plant_rate(x0, np.zeros(4), veh)[1].T @ (target - x0[0:3]), x0[7:10], x0[10:13], x0[3:7])
    ctl.derivative(first)  # the start: d20 from the first fix
    y = np.concatenate([x0, ctl.d2])
    z_ctl = closed_loop(y)[1]
    z_ref = z_ctl.copy()
    dt, worst = 0.05, 0.0
    K2, K3 = np.asarray(g.K2, float), np.asarray(g.K3, float)
    for _ in range(int(60.0 / dt)):
        k1 = closed_loop(y)[0]
        k2 = closed_loop(y + 0.5 * dt * k1)[0]
        k3 = closed_loop(y + 0.5 * dt * k2)[0]
        k4 = closed_loop(y + dt * k3)[0]
        y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        y[3:7] /= np.linalg.norm(y[3:7])
        a1 = appendix_e(z_ref, g.k1, K2, K3)
        a2 = appendix_e(z_ref + 0.5 * dt * a1, g.k1, K2, K3)
        a3 = appendix_e(z_ref + 0.5 * dt * a2, g.k1, K2, K3)
        a4 = appendix_e(z_ref + dt * a3, g.k1, K2, K3)
        z_ref = z_ref + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        worst = max(worst, np.abs(closed_loop(y)[1] - z_ref).max())
    assert worst < 1e-6, worst
    assert np.abs(z_ctl).max() > 0.1  # the errors were not zero to begin with
