"""A vehicle from its hull (usbl_homing.model.hull, `usbl-homing vehicle`): closed forms, Lamb's
table, and REMUS 100 against Prestero's (2001) coefficients, which he derived from the same
geometry (docs/vehicles.md, "A vehicle from its hull")."""

import math
import re
import tomllib

import numpy as np
import pytest

from usbl_homing.model import hull
from usbl_homing.cli import main
from usbl_homing.scenario import load_scenario, preset_text, vehicle_text

RHO_PRESTERO = 1030.0  # kg/m^3, Prestero's sea water


def test_sphere_added_mass_is_half_the_displaced_mass():
    # Lamb: a sphere's k1 = k2 = 1/2 and k' = 0
    assert hull.lamb_k_factors(1.0, 1.0) == pytest.approx((0.5, 0.5, 0.0), abs=1e-15)
    r, rho = 0.4, 1025.0
    am = hull.spheroid_added_mass(2 * r, 2 * r, rho)
    half = 0.5 * rho * 4 / 3 * math.pi * r ** 3
    assert am["X_udot"] == pytest.approx(-half, rel=1e-14)
    assert am["Y_vdot"] == pytest.approx(-half, rel=1e-14)
    # continuous through the series branch (e < 0.1) into the closed form
    for ratio in (1.001, 1.0 / math.sqrt(0.99), 1.2):  # the middle: e = 0.1, the branch
        below = hull.lamb_k_factors(ratio * (1 - 1e-7), 1.0)
        above = hull.lamb_k_factors(ratio * (1 + 1e-7), 1.0)
        np.testing.assert_allclose(below, above, atol=1e-6)


@pytest.mark.parametrize("a_over_b, k1, k2, kp", [
    # Lamb, Hydrodynamics (1932), §373, table of k1, k2, k' for prolate spheroids
    (1.50, 0.305, 0.621, 0.094), (2.00, 0.210, 0.704, 0.240), (3.99, 0.082, 0.860, 0.608),
    (6.97, 0.036, 0.933, 0.805), (9.97, 0.021, 0.960, 0.883)])
def test_lamb_k_factors_against_his_table(a_over_b, k1, k2, kp):
    np.testing.assert_allclose(hull.lamb_k_factors(a_over_b, 1.0), (k1, k2, kp), atol=1.5e-3)


def test_strip_theory_meets_lamb_for_a_slender_spheroid():
    """Strip theory (ρπR² per section) is the slender-body limit: for a spheroid of l/d = 30
    its Y_vdot is -ρV, Lamb's is -k2 ρV with k2 -> 1."""
    L, D, rho = 3.0, 0.1, 1000.0
    h = hull.Hull(L, D, 0.0, 0.0, spheroid=True)
    V = 4 / 3 * math.pi * (L / 2) * (D / 2) ** 2
    assert h.volume() == pytest.approx(V, rel=1e-5)
    strip = hull.strip_added_mass(h, rho)
    lamb = hull.spheroid_added_mass(L, D, rho)
    assert strip["Y_vdot"] == pytest.approx(-rho * V, rel=1e-5)
    assert strip["Y_vdot"] == pytest.approx(lamb["Y_vdot"], rel=0.01)
    # and I_f = ρ ∫ x² π R² dx of the displaced fluid against Lamb's k' I_f (k' -> 1 slowly)
    I_f = 4 / 15 * math.pi * rho * (L / 2) * (D / 2) ** 2 * ((L / 2) ** 2 + (D / 2) ** 2)
    assert -strip["M_qdot"] == pytest.approx(I_f, rel=0.01)
    assert lamb["M_qdot"] / strip["M_qdot"] == pytest.approx(lamb["k_prime"], rel=0.01)


def test_rigid_body_inertia_of_a_solid_spheroid():
    L, D, m = 2.0, 0.5, 100.0
    Ixx, Iyy, Izz = hull.rigid_body_inertia(hull.Hull(L, D, 0.0, 0.0, spheroid=True), m)
    a, b = L / 2, D / 2
    assert Ixx == pytest.approx(2 / 5 * m * b * b, rel=1e-4)
    assert Iyy == Izz == pytest.approx(m * (a * a + b * b) / 5, rel=1e-4)


def test_myring_profile_closes_and_holds_the_cylinder():
    h = hull.default_hull(1.33, 0.191)
    R = h.radius([0.0, h.nose_m, 0.7, h.length_m - h.tail_m, h.length_m])
    np.testing.assert_allclose(R, [0.0, 0.0955, 0.0955, 0.0955, 0.0], atol=1e-12)
    xi, R = h.stations()
    assert np.all(R <= 0.0955 + 1e-12) and np.all(R >= 0)


# ---------------------------------------------------------------- REMUS 100 against Prestero

def prestero():
    """Prestero's numbers as the repository's REMUS 100 preset types them in, with their
    sources (remus100.toml [full]: Tables C.2, C.3, C.5, C.10, B.1; axial drag)."""
    full = tomllib.loads(vehicle_text("remus100"))["full"]
    am, dv, fins = full["added_mass"], full["derivatives"], full["fins"]["coefficients"]
    return {"X_udot": am["X_udot"], "Y_vdot": am["Y_vdot"], "M_qdot": am["M_qdot"],
            "N_rdot": am["N_rdot"], "K_pdot": am["K_pdot"], "X_u|u|": dv["X_u|u|"],
            "Z_w|w|": dv["Z_w|w|"], "M_q|q|": dv["M_q|q|"], "N_r|r|": dv["N_r|r|"],
            "K_p|p|": dv["K_p|p|"], "Y_uv": dv["Y_uv"], "Y_uu_dr": fins["Y_uu_dr"],
            "M_uu_ds": fins["M_uu_ds"], "Ixx": full["inertia_kgm2"][0],
            "Iyy": full["inertia_kgm2"][1],
            # the fin-lift part of M_uq (Table C.10): the preset's M_q / U
            "M_uq_fin": -tomllib.loads(vehicle_text("remus100"))["model"]["linear_damping"][4] / 2,
            # the combined coefficients (lift with the added-mass terms, as [P] lists them)
            "Z_qdot": am["Z_qdot"], "M_uw": dv["M_uw"], "N_uv": dv["N_uv"], "Y_ur": dv["Y_ur"],
            "M_uq": dv["M_uq"]}


# tolerances for what the method should get right (docs/vehicles.md gives the reasons)
TOLERANCE = {"X_udot": 0.05, "Y_vdot": 0.10, "M_qdot": 0.10, "N_rdot": 0.10, "Z_w|w|": 0.10,
             "Iyy": 0.15, "X_u|u|": 0.25, "Y_uv": 0.20, "Y_uu_dr": 0.20, "M_uu_ds": 0.20,
             "M_uq_fin": 0.20, "Z_qdot": 0.25, "M_uw": 0.20, "N_uv": 0.20, "Y_ur": 0.20,
             "M_uq": 0.20}
NOT_ASSERTED = ("K_pdot", "K_p|p|", "M_q|q|", "N_r|r|", "Ixx")


@pytest.fixture(scope="module")
def remus():
    return hull.estimate(1.33, 0.191, 30.48, speed=2.0, rho=RHO_PRESTERO).values


def test_remus100_against_prestero(remus):
    ref = prestero()
    assert set(TOLERANCE) | set(NOT_ASSERTED) == set(ref)
    for key, tol in TOLERANCE.items():
        diff = remus[key] / ref[key] - 1.0
        assert abs(diff) <= tol, f"{key}: {remus[key]:.4g} against Prestero's {ref[key]:.4g}"


def test_remus100_table_in_the_docs_is_current(remus):
    """docs/vehicles.md's table of differences is what the tool computes now."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "vehicles.md").read_text()
    ref = prestero()
    for key in ref:
        shown = key.replace("|", "")  # X_u|u| -> X_uu: a bare | would split the table cell
        row = re.search(rf"^\| `{re.escape(shown)}` \| ([^|]+) \| ([^|]+) \| ([^|]+) \|", doc, re.M)
        assert row, f"{key} missing from docs/vehicles.md"
        mine, theirs, pct = (c.strip() for c in row.groups())
        assert float(theirs) == pytest.approx(ref[key], rel=1e-3)
        assert float(mine) == pytest.approx(remus[key], rel=5e-3)
        assert float(pct.replace("%", "").replace("−", "-")) == pytest.approx(
            100 * (remus[key] / ref[key] - 1), abs=0.6)


# ---------------------------------------------------------------- the command

def test_vehicle_command_writes_a_file_the_loader_takes(tmp_path, capsys):
    out = tmp_path / "auv.toml"
    assert main(["vehicle", "--length", "1.6", "--diameter", "0.19", "--mass", "31",
                 "--speed", "1.5", "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("auv: vehicle estimated") and "\n" not in line
    text = out.read_text()
    data = tomllib.loads(text)
    ref = tomllib.loads(vehicle_text("remus100"))
    assert {"name", "description", "length_m", "mass_kg", "source", "model",
            "actuators"} <= set(data)
    assert set(data["model"]) - set(ref["model"]) <= {"rigid_body_mass_kg", "added_mass_kg",
                                                       "rigid_body_inertia_kgm2",
                                                       "added_inertia_kgm2"}
    # every number in [model] and [actuators] carries a comment (its formula is above it)
    section = None
    for ln in text.splitlines():
        if ln.startswith("["):
            section = ln
        elif "=" in ln and not ln.startswith("#") and section in ("[model]", "[actuators]") \
                and not ln.startswith("basis"):
            assert "#" in ln, ln
    sc = load_scenario({**tomllib.loads(preset_text("paper-1")),
                        "vehicle": {"file": str(out)}})
    est = hull.estimate(1.6, 0.19, 31.0, speed=1.5).values
    np.testing.assert_allclose(np.diag(sc.vehicle.M), est["mass_matrix_kg"], rtol=1e-4)
    np.testing.assert_allclose(np.diag(sc.vehicle.J), est["inertia_kgm2"], rtol=1e-4)
    np.testing.assert_allclose(sc.vehicle.linear_damping, est["linear_damping"], rtol=1e-4)
    assert sc.vehicle.weight_N == sc.vehicle.buoyancy_N == pytest.approx(31.0 * 9.81, rel=1e-4)
    # nothing overwritten
    before = out.read_text()
    assert main(["vehicle", "--length", "2", "--diameter", "0.2", "--mass", "50", "--out",
                 str(out)]) == 2
    assert "exists" in capsys.readouterr().err and out.read_text() == before


@pytest.mark.parametrize("args, option", [
    (["--length", "0.2", "--diameter", "0.3", "--mass", "5"], "--diameter"),
    (["--length", "1", "--diameter", "0.1", "--mass", "-5"], "--mass"),
    (["--length", "1", "--diameter", "0.1", "--mass", "5", "--nose", "0.6", "--tail", "0.6"],
     "--nose"),
    (["--length", "1", "--diameter", "0.1", "--mass", "5", "--fin-position", "1.5"],
     "--fin-position")])
def test_vehicle_command_bad_input_is_one_line(tmp_path, capsys, args, option):
    try:
        code = main(["vehicle", *args, "--out", str(tmp_path / "v.toml")])
    except SystemExit as exc:  # argparse's own refusal of a malformed number
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert option in err[-1] and not (tmp_path / "v.toml").exists()


def test_spheroid_option_writes_lamb_added_mass(tmp_path):
    out = tmp_path / "sph.toml"
    assert main(["-q", "vehicle", "--length", "1.33", "--diameter", "0.191", "--mass", "30.48",
                 "--added-mass", "spheroid", "--out", str(out)]) == 0
    data = tomllib.loads(out.read_text())
    lamb = hull.spheroid_added_mass(1.33, 0.191, 1025.0)
    np.testing.assert_allclose(data["model"]["added_mass_kg"],
                               [-lamb["X_udot"], -lamb["Y_vdot"], -lamb["Z_wdot"]], rtol=1e-4)


def test_full_tables_load_with_fins(tmp_path):
    """The file's [full] tables make the full plant with fins; the fin and lift terms have
    the signs of Prestero's REMUS table (a tail fin: N_uu_dr, M_uu_ds < 0; lift M_uw < 0)."""
    out = tmp_path / "f.toml"
    assert main(["-q", "vehicle", "--length", "1.33", "--diameter", "0.191", "--mass", "30.48",
                 "--out", str(out)]) == 0
    data = tomllib.loads(preset_text("paper-3"))
    data["vehicle"] = {"file": str(out)}
    data["plant"] = {"model": "full"}
    data["actuators"]["model"] = "fins"
    data["uncertainty"]["fraction"] = 0.0
    sc = load_scenario(data)
    assert sc.plant.model == "full" and sc.plant.actuators == "fins"
    full = tomllib.loads(out.read_text())["full"]
    ref = tomllib.loads(vehicle_text("remus100"))["full"]
    for key in ("Y_uu_dr", "N_uu_dr", "Z_uu_ds", "M_uu_ds"):
        assert np.sign(full["fins"]["coefficients"][key]) == np.sign(
            ref["fins"]["coefficients"][key])
    assert full["derivatives"]["M_uw"] < 0 < full["derivatives"]["N_uv"]  # lift only: stabilising
    M = sc.plant.full.M_RB + sc.plant.full.M_A
    assert np.all(np.linalg.eigvalsh(M) > 0)
