"""The full 6-DOF plant (plant_full.py) is the sources' vehicle, and the reduced plant is
unchanged.

Every reference number below is typed in from the sources, independently of the vehicle TOML
files: Healey & Lienard (1993) as listed in Fossen's MSS ``CRAFT/AUV/models/npsauv.m``
(primed), and Prestero (2001), his combined coefficient table (SI).
"""

import json
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import fsolve

from usbl_homing.model.plant_full import (N_SCRATCH, full_derivative, full_model_from_table,
                                    preset_full_model, rk4_full_inplace)
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import ScenarioError, load_scenario, preset_text
from usbl_homing.engine.simulation import COLUMNS
from usbl_homing.model.vehicle import ParameterError, Vehicle, plant_derivative

# ---- Healey & Lienard via MSS npsauv.m (primed), rho = 1025, L = 5.3
RHO, L = 1025.0, 5.3
R2, R3, R4, R5 = (0.5 * RHO * L ** n for n in (2, 3, 4, 5))
M_NPS = 53400.0 / 9.81
NPS = dict(Yv=-1.0e-1, Yr=3.0e-2, Nv=-7.4e-3, Nr=-1.6e-2, Yvdot=-5.5e-2, Yrdot=1.2e-3,
           Nvdot=1.2e-3, Nrdot=-3.4e-3, Iz=13587.0, Zw=-3.0e-1, Zq=-1.4e-1, Mw=1.0e-1,
           Mq=-6.8e-2, Zwdot=-2.4e-1, Zqdot=-6.8e-3, Mwdot=-6.8e-3, Mqdot=-1.7e-2, Iy=13587.0,
           Ydr=2.7e-2, Ndr=-1.3e-2, Cd0=0.00385, Cdy=0.5, H=0.53)
# ---- Prestero (2001), SI
M_REMUS = 299.0 / 9.81
REMUS = dict(Yuv=-28.6, Yur=5.22, Nuv=-24.0, Nur=-2.00, Yvdot=-35.5, Yrdot=1.93, Nvdot=1.93,
             Nrdot=-4.88, Izz=3.45, Zuw=-28.6, Zuq=-5.22, Muw=24.0, Muq=-2.00, Zwdot=-35.5,
             Zqdot=-1.93, Mwdot=-1.93, Mqdot=-4.88, Iyy=3.45, Yvv=-131.0, Yrr=0.632,
             Nvv=-3.18, Nrr=-94.0, Yuudr=9.64, Nuudr=-6.15, Xuu=-1.62, Xprop=3.86)


def nps_tables(u):
    """(M, A) of the sway-yaw [v, r] and heave-pitch [w, q] equations M ẋ = A x at speed u,
    with the rigid-body terms -m u r (sway) and +m u q (heave) of Newton's equations."""
    c = NPS
    sy_M = np.array([[M_NPS - R3 * c["Yvdot"], -R4 * c["Yrdot"]],
                     [-R4 * c["Nvdot"], c["Iz"] - R5 * c["Nrdot"]]])
    sy_A = u * np.array([[R2 * c["Yv"], R3 * c["Yr"] - M_NPS], [R3 * c["Nv"], R4 * c["Nr"]]])
    hp_M = np.array([[M_NPS - R3 * c["Zwdot"], -R4 * c["Zqdot"]],
                     [-R4 * c["Mwdot"], c["Iy"] - R5 * c["Mqdot"]]])
    hp_A = u * np.array([[R2 * c["Zw"], R3 * c["Zq"] + M_NPS], [R3 * c["Mw"], R4 * c["Mq"]]])
    return sy_M, sy_A, hp_M, hp_A


def remus_tables(u):
    c = REMUS
    sy_M = np.array([[M_REMUS - c["Yvdot"], -c["Yrdot"]], [-c["Nvdot"], c["Izz"] - c["Nrdot"]]])
    sy_A = u * np.array([[c["Yuv"], c["Yur"] - M_REMUS], [c["Nuv"], c["Nur"]]])
    hp_M = np.array([[M_REMUS - c["Zwdot"], -c["Zqdot"]], [-c["Mwdot"], c["Iyy"] - c["Mqdot"]]])
    hp_A = u * np.array([[c["Zuw"], c["Zuq"] + M_REMUS], [c["Muw"], c["Muq"]]])
    return sy_M, sy_A, hp_M, hp_A


def level_state(u):
    x = np.zeros(13)
    x[3] = 1.0
    x[7] = u
    return x


def plant_linearisation(fm, u, rows, h=1e-8):
    """(M_sub, A_sub) of the plant at straight level flight by central finite differences of
    the generalized force M ν̇ (the other degrees of freedom held at zero). The quadratic
    c v|v| terms leave c h in a central difference: 1.3e-6 for REMUS's Y_v|v|."""
    fa = fm.arrays()
    M = fm.M
    x0 = level_state(u)

    def force(x):
        return M @ full_derivative(x, np.zeros(6), np.zeros(4), False, fa, np.zeros(3))[7:13]

    A = np.zeros((2, 2))
    for c, j in enumerate(rows):
        xp, xm = x0.copy(), x0.copy()
        xp[7 + j] += h
        xm[7 + j] -= h
        A[:, c] = (force(xp) - force(xm))[rows] / (2 * h)
    return M[np.ix_(rows, rows)], A


def eig(M, A):
    return np.sort_complex(np.linalg.eigvals(np.linalg.solve(M, A)))


@pytest.mark.parametrize("name, tables, u", [("npsauv2", nps_tables, 2.0),
                                              ("npsauv2", nps_tables, 1.5),
                                              ("remus100", remus_tables, 1.5),
                                              ("remus100", remus_tables, 2.0)])
def test_linearised_eigenvalues_equal_the_source_table(name, tables, u):
    fm = preset_full_model(name)
    sy_M, sy_A, hp_M, hp_A = tables(u)
    for rows, M_ref, A_ref in (([1, 5], sy_M, sy_A), ([2, 4], hp_M, hp_A)):
        M, A = plant_linearisation(fm, u, rows)
        np.testing.assert_allclose(M, M_ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(A, A_ref, rtol=1e-6, atol=1e-6 * np.abs(A_ref).max())
        np.testing.assert_allclose(eig(M, A), eig(M_ref, A_ref), rtol=1e-5)


def test_nps_sway_yaw_stable_and_reduced_unstable_at_2mps():
    """Issue 14's numbers: Healey's vehicle is stable in sway-yaw at 2 m/s (slowest
    eigenvalue about -0.20 1/s), the law's reduced model of it is not (about +0.22 1/s)."""
    e = eig(*nps_tables(2.0)[0:2]).real
    assert e.max() == pytest.approx(-0.2045, abs=5e-4)
    veh = load_scenario("monte-carlo").vehicle  # npsauv2, reduced
    va = veh.arrays()

    def f(x):
        return plant_derivative(x, np.zeros(4), va, np.zeros(3))

    x0, h = level_state(2.0), 1e-8  # the v|v| terms leave Y_vv h / m_v in a central difference
    A = np.zeros((2, 2))
    for c, j in enumerate((8, 12)):
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        A[:, c] = (f(xp) - f(xm))[[8, 12]] / (2 * h)
    # the reduced model's sway-yaw matrix in closed form: N_v = -(m_v - m_u) u (Munk),
    # N_r = -N_r,lin, Y_r = -m_u u, from -S(ω)M v and -S(v)M v of (2)
    Mv, J, lin = np.diag(veh.M), np.diag(veh.J), veh.linear_damping
    A_ref = np.array([[-lin[1] / Mv[1], -Mv[0] * 2.0 / Mv[1]],
                      [-(Mv[1] - Mv[0]) * 2.0 / J[2], -lin[5] / J[2]]])
    np.testing.assert_allclose(A, A_ref, rtol=1e-6)
    assert np.linalg.eigvals(A).real.max() == pytest.approx(0.218, abs=1e-3)


def test_nps_mass_matrix_diagonal_matches_the_reduced_preset():
    """The full M's diagonal equals the hand-computed m_u.. and J of npsauv2's [model]."""
    fm = preset_full_model("npsauv2")
    veh = load_scenario("monte-carlo").vehicle
    np.testing.assert_allclose(np.diag(fm.M)[0:3], np.diag(veh.M), rtol=2e-5)
    np.testing.assert_allclose(np.diag(fm.M)[3:6], np.diag(veh.J), rtol=2e-5)
    # off-diagonal terms the reduction dropped: -m z_G - r4 Y_pdot, and -r4 Y_rdot
    assert fm.M[1, 3] == pytest.approx(-M_NPS * 0.061 - R4 * 1.2e-4)
    assert fm.M[1, 5] == pytest.approx(-R4 * NPS["Yrdot"])


def run_straight(fm, tau6, fins, eps_on, u0, t_end, dt=0.02):
    fa = fm.arrays()
    x = level_state(u0)
    work, s = np.empty((5, 13)), np.empty(N_SCRATCH)
    rs = []
    for k in range(int(round(t_end / dt))):
        rk4_full_inplace(x, tau6, fins, eps_on, dt, fa, np.zeros(3), work, s)
        rs.append(x[12])
    return x, np.array(rs)


def test_nps_top_speed_is_0p012_n_at_1500_rpm():
    """Healey's propulsion: at the propeller's top 1500 rpm the vehicle settles where η = 1,
    u = 0.012 n (n in rad/s) = 1.885 m/s (MSS npsauv.m's self-propulsion point)."""
    fm = preset_full_model("npsauv2")
    n = 1500 * 2 * np.pi / 60
    thrust = R2 * NPS["Cd0"] * (0.012 * n) ** 2
    assert fm.max_thrust_N == pytest.approx(thrust, rel=1e-12)
    x, _ = run_straight(fm, np.array([thrust, 0, 0, 0, 0, 0.0]), np.zeros(4), True, 1.0, 400)
    assert x[7] == pytest.approx(0.012 * n, rel=1e-4)


def test_remus_steady_speed_under_prestero_thrust():
    """Prestero's steady thrust X_prop = 3.86 N against X_u|u| = -1.62 kg/m: straight level
    flight at u = sqrt(3.86 / 1.62) = 1.544 m/s is an equilibrium of the plant (ν̇ = 0), and
    the surge rate changes sign there. (It is not an attracting one: Prestero's vehicle is
    open-loop unstable in heave-pitch, and started from 1 m/s it settles into a ±18 deg
    porpoising cycle at a mean 1.49 m/s; see the eigenvalue test.)"""
    fm = preset_full_model("remus100")
    fa = fm.arrays()
    u_ss = np.sqrt(REMUS["Xprop"] / -REMUS["Xuu"])
    tau6 = np.array([REMUS["Xprop"], 0, 0, 0, 0, 0.0])
    rates = full_derivative(level_state(u_ss), tau6, np.zeros(4), False, fa, np.zeros(3))
    np.testing.assert_allclose(rates[7:13], 0.0, atol=1e-13)
    for du, sign in ((-0.01, 1.0), (0.01, -1.0)):
        r = full_derivative(level_state(u_ss + du), tau6, np.zeros(4), False, fa, np.zeros(3))
        assert np.sign(r[7]) == sign


def test_nps_turning_rate_under_rudder_matches_the_source_equations():
    """Steady turn at 1500 rpm: the plant's yaw rate equals the solution of the source's
    sway and yaw equations, A [v, r] + (cross-flow integral) = -[r2 Y_δr, r3 N_δr] u² δ at
    the plant's settled u (fsolve, scipy quad for the integral). Tolerance 1 % (0.5 % seen):
    the plant also has roll, heave and pitch coupling and the midpoint strips, which the
    2-DOF source equations omit; the linear equations alone would be 1.1 % (1 deg) and 6 %
    (5 deg) off."""
    fm = preset_full_model("npsauv2")
    thrust = fm.max_thrust_N
    c = 0.5 * RHO * NPS["Cdy"] * NPS["H"]
    for deg in (1.0, 5.0):
        d = np.deg2rad(deg)
        x, rs = run_straight(fm, np.array([thrust, 0, 0, 0, 0, 0.0]),
                             np.array([d, 0, 0, 0]), True, 1.885, 300)
        u = x[7]
        _, A, _, _ = nps_tables(u)
        b = -np.array([R2 * NPS["Ydr"], R3 * NPS["Ndr"]]) * u * u * d

        def F(z):
            v, r = z
            y = quad(lambda s: -c * (v + s * r) * abs(v + s * r), -L / 2, L / 2)[0]
            n = quad(lambda s: -c * s * (v + s * r) * abs(v + s * r), -L / 2, L / 2)[0]
            return (A @ z - b)[0] + y, (A @ z - b)[1] + n
        v_lin, r_lin = np.linalg.solve(A, b)
        v_nl, r_nl = fsolve(F, [v_lin, r_lin], xtol=1e-12)
        assert x[12] == pytest.approx(r_nl, rel=0.01)
        assert abs(r_nl) < abs(r_lin)  # the cross-flow drag slows the turn
        assert r_nl < 0  # positive rudder turns the NPS AUV to port (N_δr < 0)


def test_remus_turning_rate_under_rudder_matches_the_source_equations():
    """Prestero's vehicle is open-loop unstable in yaw (see the eigenvalue test), so its turn
    is set by the quadratic cross-flow terms: the plant's steady yaw rate at 10 deg rudder
    equals the solution of Prestero's sway and yaw equations at the plant's u (within 1 %)."""
    fm = preset_full_model("remus100")
    d = np.deg2rad(10.0)
    x, rs = run_straight(fm, np.array([REMUS["Xprop"], 0, 0, 0, 0, 0.0]),
                         np.array([d, 0, 0, 0]), False, 1.5, 300)
    u = x[7]
    c, m = REMUS, M_REMUS

    def F(z):
        v, r = z
        return (c["Yvv"] * v * abs(v) + c["Yrr"] * r * abs(r) + c["Yuv"] * u * v
                + (c["Yur"] - m) * u * r + c["Yuudr"] * u * u * d,
                c["Nvv"] * v * abs(v) + c["Nrr"] * r * abs(r) + c["Nuv"] * u * v
                + c["Nur"] * u * r + c["Nuudr"] * u * u * d)
    v_ref, r_ref = fsolve(F, [0.1, -0.2], xtol=1e-12)
    assert np.mean(rs[-2500:]) == pytest.approx(r_ref, rel=0.01)
    assert r_ref < 0  # positive rudder turns the REMUS to port (N_uudr < 0)


def test_full_model_with_diagonal_tables_is_the_reduced_model():
    """A full model built from a reduced vehicle (M_A = M - m, C_A on, the same damping and
    r_B) has the rates of (2): Kirchhoff's C(ν)ν reduces to -S(ω)Mv, -S(v)Mv - S(ω)Jω."""
    rng = np.random.default_rng(5)
    veh = Vehicle(name="t", M=np.diag([40.0, 70.0, 80.0]), J=np.diag([2.0, 9.0, 11.0]),
                  linear_damping=[1.0, 30.0, 40.0, 2.0, 8.0, 9.0],
                  quadratic_damping=[2.0, 100.0, 120.0, 0.3, 50.0, 60.0],
                  weight_N=300.0, buoyancy_N=310.0, r_B=[0.01, -0.02, -0.03])
    m = veh.weight_N / 9.81
    Ix = 1.2
    table = {
        "units": "SI", "weight_N": veh.weight_N, "buoyancy_N": veh.buoyancy_N,
        "inertia_kgm2": [Ix, 5.0, 6.0], "center_of_buoyancy_m": list(veh.r_B),
        "added_mass_coriolis": True,
        "added_mass": {"X_udot": m - 40.0, "Y_vdot": m - 70.0, "Z_wdot": m - 80.0,
                       "K_pdot": Ix - 2.0, "M_qdot": 5.0 - 9.0, "N_rdot": 6.0 - 11.0},
        "derivatives": {},
    }
    for i, (F, a) in enumerate(zip("XYZKMN", "uvwpqr")):
        table["derivatives"][f"{F}_{a}"] = -veh.linear_damping[i]
        table["derivatives"][f"{F}_{a}|{a}|"] = -veh.quadratic_damping[i]
    fa = full_model_from_table(table).arrays()
    va = veh.arrays()
    for _ in range(20):
        x = np.concatenate([rng.normal(size=3), rng.normal(size=4), rng.normal(size=3),
                            rng.normal(size=3)])
        x[3:7] /= np.linalg.norm(x[3:7])
        tau = rng.normal(size=4) * 10
        tau6 = np.array([tau[0], 0, 0, tau[1], tau[2], tau[3]])
        vc = rng.normal(size=3)
        np.testing.assert_allclose(
            full_derivative(x, tau6, np.zeros(4), False, fa, vc),
            plant_derivative(x, tau, va, vc), rtol=1e-10, atol=1e-12)


def test_unforced_undamped_full_plant_conserves_kinetic_energy():
    """C(ν) in Kirchhoff's form is skew-symmetric: with no damping, W = B and r_G = r_B = 0,
    ½ νᵀ M ν is constant (NPS masses, products of inertia and added-mass couplings)."""
    import tomllib
    from importlib import resources
    data = tomllib.loads((resources.files("usbl_homing") / "vehicles" / "npsauv2.toml")
                         .read_text())["full"]
    data = {k: v for k, v in data.items() if k not in (
        "derivatives", "crossflow", "fins", "propeller", "propeller_wake")}
    data["derivatives"] = {}
    data["center_of_gravity_m"] = [0.0, 0.0, 0.0]
    data["added_mass_coriolis"] = True
    fm = full_model_from_table(data)
    fa = fm.arrays()
    x = level_state(2.0)
    x[8:13] = [0.3, -0.2, 0.05, 0.1, -0.08]
    work, s = np.empty((5, 13)), np.empty(N_SCRATCH)

    def energy(x):
        nu = x[7:13]
        return 0.5 * nu @ fm.M @ nu
    e0 = energy(x)
    for _ in range(2000):
        rk4_full_inplace(x, np.zeros(6), np.zeros(4), False, 0.01, fa, np.zeros(3), work, s)
    assert energy(x) == pytest.approx(e0, rel=1e-8)


def test_bad_full_tables_raise_errors_naming_the_field():
    base = {"units": "SI", "weight_N": 100.0, "inertia_kgm2": [1.0, 2.0, 2.0],
            "added_mass": {}, "derivatives": {}}
    with pytest.raises(ParameterError, match=r"vehicle\.full\.derivatives\.Y_vx"):
        full_model_from_table({**base, "derivatives": {"Y_vx": 1.0}})
    with pytest.raises(ParameterError, match=r"vehicle\.full\.added_mass\.Y_rdot.*N_vdot"):
        full_model_from_table({**base, "added_mass": {"Y_rdot": 1.0}})
    with pytest.raises(ParameterError, match=r"vehicle\.full\.added_mass: .*positive definite"):
        full_model_from_table({**base, "added_mass": {"X_udot": 1000.0}})
    with pytest.raises(ParameterError, match=r"vehicle\.full\.bogus: unknown key"):
        full_model_from_table({**base, "bogus": 1})
    with pytest.raises(ParameterError, match=r"vehicle\.full\.derivatives\.Y_v: linear"):
        full_model_from_table({**base, "units": "prime", "length_m": 2.0,
                               "derivatives": {"Y_v": -1.0}})


def scenario_with(name, **tables):
    import tomllib
    data = tomllib.loads(preset_text(name))
    for key, val in tables.items():
        data.setdefault(key, {}).update(val)
    return load_scenario(data, name=name)


def test_scenario_keys_and_their_errors():
    assert load_scenario("monte-carlo").plant.model == "reduced"
    sc = scenario_with("monte-carlo", plant={"model": "full"}, uncertainty={"fraction": 0.0})
    assert sc.plant.model == "full" and sc.plant.full.name == "npsauv2"
    assert sc.law_vehicle is sc.vehicle  # the law keeps the reduced nominal model
    with pytest.raises(ScenarioError, match=r"uncertainty\.fraction"):
        scenario_with("monte-carlo", plant={"model": "full"})
    with pytest.raises(ScenarioError, match=r"plant\.model: must be one of"):
        scenario_with("monte-carlo", plant={"model": "exact"})
    with pytest.raises(ScenarioError, match=r"plant\.colour: unknown key"):
        scenario_with("monte-carlo", plant={"colour": "red"})


def test_full_plant_runs_in_both_loops_and_logs_applied_forces():
    """The continuous loop takes the full plant with ideal actuators: applied = commanded."""
    sc = scenario_with("paper-1", plant={"model": "full"}, simulation={"t_max_s": 20.0})
    tr = simulate(sc)
    assert np.isfinite(tr.final_state).all()
    for a, b in (("tau_applied_u", "tau_u"), ("tau_applied_p", "tau_p"),
                 ("tau_applied_q", "tau_q"), ("tau_applied_r", "tau_r")):
        np.testing.assert_array_equal(tr[a], tr[b])
    np.testing.assert_array_equal(tr["tau_applied_v"], 0.0)
    # and it is a different plant from the reduced one
    ref = simulate(scenario_with("paper-1", simulation={"t_max_s": 20.0}))
    assert np.abs(tr["yaw"] - ref["yaw"]).max() > 1e-3


GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_reduced.json").read_text())
GOLDEN_COMMIT = GOLDEN.pop("_commit")


@pytest.mark.parametrize("key", sorted(GOLDEN))
def test_reduced_plant_agrees_with_the_golden_runs(key):
    """A stored golden, compared with a tolerance (goldens come from another machine: numpy's
    BLAS kernel and so the last bits differ between CPUs). paper-1/0 stored from main without
    the full plant (commit GOLDEN_COMMIT, by tests/data/make_golden_reduced.py, on an Intel
    Xeon); monte-carlo/3 and paper-3/1 remade (their own ``commit`` and ``why``, on an AMD
    EPYC) when the sampled law's state began to start from the first fix:
    the reduced plant's end, status and row count exactly, its final state and metrics to
    rtol 1e-9. Bit-for-bit equality is asserted only between results computed on one machine
    (test_lanes.py, test_campaign.py, test_verdicts.py)."""
    ref = GOLDEN[key]
    name, seed = key.split("/")
    sc = load_scenario(name)
    tr = simulate(sc, seed=int(seed))
    n0 = len(ref["columns"])
    assert list(COLUMNS[:n0]) == ref["columns"]
    assert (tr.end, tr.status_name, tr.data.shape[0]) == (ref["end"], ref["status"], ref["rows"])
    unhex = lambda xs: np.array([float.fromhex(x) for x in xs])  # noqa: E731
    np.testing.assert_allclose(tr.final_state, unhex(ref["final_state"]), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tr.metrics, unhex(ref["metrics"]), rtol=1e-9, atol=1e-9)


def test_a_user_vehicle_gives_its_own_full_tables(tmp_path):
    """vehicle.file with a [full] table, and an inline [vehicle.full] that replaces the
    preset's (here Prestero's measured buoyancy, ≈ 306 N: the vehicle rises)."""
    import tomllib
    from importlib import resources
    text = (resources.files("usbl_homing") / "vehicles" / "remus100.toml").read_text()
    path = tmp_path / "myauv.toml"
    path.write_text(text.replace('name = "remus100"', 'name = "myauv"'))
    data = tomllib.loads(preset_text("monte-carlo"))
    data.update(vehicle={"file": str(path)}, plant={"model": "full"},
                uncertainty={"fraction": 0.0})
    sc = load_scenario(data)
    assert sc.plant.full.name == "myauv"
    np.testing.assert_array_equal(sc.plant.full.M, preset_full_model("remus100").M)
    full = tomllib.loads(text)["full"]
    full["buoyancy_N"] = 306.0
    sc = scenario_with("monte-carlo", vehicle={"preset": "remus100", "full": full},
                       plant={"model": "full"}, uncertainty={"fraction": 0.0})
    assert sc.plant.full.buoyancy_N == 306.0
    rates = full_derivative(level_state(0.0), np.zeros(6), np.zeros(4), False,
                            sc.plant.full.arrays(), np.zeros(3))
    assert rates[9] == pytest.approx(-(306.0 - 299.0) * np.linalg.inv(sc.plant.full.M)[2, 2],
                                     rel=1e-12)  # net upward force (W - B) on ẇ
    with pytest.raises(ScenarioError, match=r"vehicle\.full: used only with plant\.model"):
        scenario_with("monte-carlo", vehicle={"preset": "remus100", "full": full})
    bad = dict(full, derivatives={"N_ur": "fast"})
    with pytest.raises(ScenarioError, match=r"vehicle\.full\.derivatives\.N_ur: must be"):
        scenario_with("monte-carlo", vehicle={"preset": "remus100", "full": bad},
                      plant={"model": "full"}, uncertainty={"fraction": 0.0})


# ---- docs/vehicles.md's open-loop table (issue 21, item 6): every cell computed here

def reduced_preset_vehicle(name):
    data = tomllib.loads(preset_text("paper-1"))
    data["vehicle"] = {"preset": name, "ballast": "neutral"}
    data["controller"]["k1"] = 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_scenario(data).vehicle


def open_loop_eigenvalues(name, plant, u, h=1e-7):
    """Eigenvalues (1/s, sorted) of straight level flight at speed u:
    "sway-yaw" / "heave-pitch": (v, r) / (w, q) with the other motions held (the 2x2
    M_sub ẋ = A_sub x of the sources' tables); "lateral" / "longitudinal": the whole 6-DOF
    ν linearisation, which at level flight splits into (v, p, r) and (u, w, q) (checked);
    "longitudinal+theta": (u, w, q, θ) with θ̇ = q and the hydrostatic moment."""
    if plant == "reduced":
        veh = reduced_preset_vehicle(name)
        va = veh.arrays()
        M = np.zeros((6, 6))
        M[0:3, 0:3], M[3:6, 3:6] = veh.M, veh.J

        def rates(x):
            return plant_derivative(x, np.zeros(4), va, np.zeros(3))
    else:
        fm = preset_full_model(name)
        fa = fm.arrays()
        M = fm.M

        def rates(x):
            return full_derivative(x, np.zeros(6), np.zeros(4), False, fa, np.zeros(3))

    def force(x):
        return M @ rates(x)[7:13]

    x0 = level_state(u)
    A = np.zeros((6, 6))
    for j in range(6):
        xp, xm = x0.copy(), x0.copy()
        xp[7 + j] += h
        xm[7 + j] -= h
        A[:, j] = (force(xp) - force(xm)) / (2 * h)
    xp, xm = x0.copy(), x0.copy()
    xp[3:7] = [np.cos(h / 2), 0.0, np.sin(h / 2), 0.0]
    xm[3:7] = [np.cos(h / 2), 0.0, -np.sin(h / 2), 0.0]
    a_theta = (force(xp) - force(xm)) / (2 * h)
    lat, lon = [1, 3, 5], [0, 2, 4]

    def split(Ms, As, n_nu=6):
        """Eigenvalues of Ms⁻¹As, each given to the set (lateral or longitudinal) that holds
        most of its eigenvector's ν part (NPS AUV II's I_xy = I_yz = -13.6 kg m² couple the
        two sets a little; the reduced plant and REMUS 100 not at all)."""
        lam, vec = np.linalg.eig(np.linalg.solve(Ms, As))
        w_lat = np.linalg.norm(vec[lat], axis=0)
        w_lon = np.linalg.norm(vec[[k for k in range(Ms.shape[0]) if k not in lat]], axis=0)
        assert np.all(np.maximum(w_lat, w_lon) > 50 * np.minimum(w_lat, w_lon))
        return (np.sort_complex(lam[w_lat > w_lon]), np.sort_complex(lam[w_lat < w_lon]))

    def held(rows):
        return np.sort_complex(np.linalg.eigvals(np.linalg.solve(M[np.ix_(rows, rows)],
                                                                 A[np.ix_(rows, rows)])))
    lateral, longitudinal = split(M, A)
    M7, A7 = np.eye(7), np.zeros((7, 7))
    M7[0:6, 0:6], A7[0:6, 0:6], A7[0:6, 6] = M, A, a_theta
    A7[6, 4] = 1.0  # θ̇ = q at level flight
    lateral7, with_theta = split(M7, A7)
    np.testing.assert_allclose(lateral7, lateral, rtol=1e-4)  # θ touches it via I_xy only
    return {"sway-yaw": held([1, 5]), "heave-pitch": held([2, 4]), "lateral": lateral,
            "longitudinal": longitudinal, "longitudinal+theta": with_theta}


def _cell_numbers(cell):
    """'-0.032 ± 0.126j, **+0.829**' -> sorted complex numbers."""
    out = []
    for re_, im in re.findall(r"([+-]?\d+\.\d+)(?: ± (\d+\.\d+)j)?", cell.replace("*", "")):
        if im:
            out += [complex(float(re_), float(im)), complex(float(re_), -float(im))]
        else:
            out.append(complex(float(re_), 0.0))
    return np.sort_complex(np.array(out))


def test_open_loop_table_in_the_docs_is_computed():
    """Every number in docs/vehicles.md's open-loop table, to its printed precision: the held
    2x2 blocks and the 6-DOF ones are different numbers (NPS AUV II at 1.5 m/s: sway-yaw held
    -0.1534 / -0.5499, 6-DOF lateral -0.1508 / -0.5508 / -1.597)."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "vehicles.md").read_text()
    lines = doc.split("## Open-loop stability")[1].splitlines()
    head = next(k for k, line in enumerate(lines) if line.startswith("| vehicle, u |"))
    rows = [r for r in lines[head + 2:head + 20] if r.startswith("|")]
    rows = rows[:next((k for k in range(len(rows)) if not rows[k].startswith("| ")), len(rows))]
    assert len(rows) == 8
    names = {"NPS AUV II": "npsauv2", "REMUS 100": "remus100"}
    keys = ("sway-yaw", "heave-pitch", "lateral", "longitudinal", "longitudinal+theta")
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        vehicle, speed = cells[0].rsplit(", ", 1)
        plant = "reduced" if cells[1] == "reduced" else "full"
        got = open_loop_eigenvalues(names[vehicle], plant, float(speed.split()[0]))
        for key, cell in zip(keys, cells[2:]):
            shown = _cell_numbers(cell)
            assert len(shown) == len(got[key]), (row, key)
            np.testing.assert_allclose(shown, got[key], rtol=0, atol=6e-4, err_msg=f"{row} {key}")
            # bold marks exactly the unstable ones
            bold = [float(x) > 0 for x in re.findall(r"\*\*([+-]?\d+\.\d+)", cell)]
            assert all(bold) and len(bold) == len({round(z.real, 3) for z in got[key]
                                                    if z.real > 5e-4}), (row, key)
    nps = open_loop_eigenvalues("npsauv2", "full", 1.5)
    np.testing.assert_allclose(nps["sway-yaw"].real, [-0.5499, -0.1534], atol=1e-4)
    np.testing.assert_allclose(nps["heave-pitch"].real, [-0.6402, -0.4725], atol=1e-4)
    remus = open_loop_eigenvalues("remus100", "full", 1.5)
    for key in ("sway-yaw", "heave-pitch"):
        np.testing.assert_allclose(remus[key].real, [-2.2737, 0.9952], atol=1e-4)


@pytest.mark.parametrize("name", ["npsauv2", "remus100"])
def test_unforced_undamped_full_plant_conserves_energy_with_its_cg(name):
    """With the sources' own centre of gravity (z_G = 6.1 cm NPS, 1.96 cm REMUS, below the
    CB at the origin), W = B and no damping, the energy ½ νᵀ M ν + U is constant, with the
    potential of the restoring moment written here: U = -W z_G R33 (R33 = cos φ cos θ, the
    body z axis' NED down component). 40 s from a tilted, tumbling start, RK4 at 0.005 s;
    U changes by a sizeable part of the kinetic energy on the way."""
    import tomllib
    from importlib import resources
    data = tomllib.loads((resources.files("usbl_homing") / "vehicles" / f"{name}.toml")
                         .read_text())["full"]
    data = {k: v for k, v in data.items() if k not in (
        "derivatives", "crossflow", "fins", "propeller", "propeller_wake")}
    data["derivatives"] = {}
    data["buoyancy_N"] = data["weight_N"]
    data["added_mass_coriolis"] = True
    z_G = data["center_of_gravity_m"][2]
    assert z_G > 0.0 and data["center_of_gravity_m"][:2] == [0.0, 0.0]
    fm = full_model_from_table(data)
    fa = fm.arrays()
    W = data["weight_N"]
    x = level_state(1.0)
    phi, theta = 0.4, -0.3
    x[3:7] = [np.cos(phi / 2) * np.cos(theta / 2), np.sin(phi / 2) * np.cos(theta / 2),
              np.cos(phi / 2) * np.sin(theta / 2), -np.sin(phi / 2) * np.sin(theta / 2)]
    x[8:13] = [0.2, -0.1, 0.3, -0.2, 0.1]
    work, s = np.empty((5, 13)), np.empty(N_SCRATCH)

    def energy(x):
        qw, qx, qy, qz = x[3:7] / np.linalg.norm(x[3:7])
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        nu = x[7:13]
        return 0.5 * nu @ fm.M @ nu, -W * z_G * r33
    kin0, pot0 = energy(x)
    spread = []
    for _ in range(8000):
        rk4_full_inplace(x, np.zeros(6), np.zeros(4), False, 0.005, fa, np.zeros(3), work, s)
        spread.append(energy(x)[1])
    kin, pot = energy(x)
    assert kin + pot == pytest.approx(kin0 + pot0, abs=1e-7 * kin0)
    assert max(spread) - min(spread) > 0.05 * kin0  # the potential takes part
