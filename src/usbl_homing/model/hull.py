"""A vehicle from its hull: the coefficients of model (2) estimated from the length, diameter
and mass of a torpedo-shaped AUV, each with its formula and source (``usbl-homing vehicle``).

Pure functions in SI units, body axes at the centre of buoyancy (x forward, z down), signs as
the sources give them (a derivative such as ``Y_vdot`` is negative); ``estimate`` collects
them and ``vehicle_toml`` writes a vehicle file in the presets' format with the magnitudes
that model (2) takes. Sources (cited by tag in the comments of the file written):

- [Lamb] H. Lamb, *Hydrodynamics*, 6th ed., 1932, §373: added mass of a prolate spheroid,
  the k-factors k1, k2, k'. Also T. I. Fossen, *Handbook of Marine Craft Hydrodynamics and
  Motion Control*, 2nd ed., Wiley, 2021 [F21] (the spheroid approximation of an AUV hull).
- [Myring] D. F. Myring, "A theoretical study of body drag in subcritical axisymmetric flow",
  *Aeronautical Quarterly* 27(3):186-194, 1976: the nose-cylinder-tail hull profile.
- [P] T. Prestero, *Verification of a six-degree of freedom simulation model for the REMUS
  autonomous underwater vehicle*, MSc thesis, MIT/WHOI, 2001, ch. 4: every coefficient from
  the geometry: strip-theory added mass (a circle's 2-D added mass ρπR², fins by the
  cruciform-section formula), Hoerner's axial drag and body lift, the cylinder cross-flow
  drag, fin lift from the lifting-line slope.
- [H] S. F. Hoerner, *Fluid-Dynamic Drag*, 1965 (the form factor of a streamlined body, a
  cylinder's cross-flow C_d = 1.1) and *Fluid-Dynamic Lift*, 1985 (body lift slope
  C_ydβ = 0.003 l/d per degree), as used in [P].
- [ITTC57] the ITTC 1957 model-ship correlation line, C_f = 0.075 / (log10 Re - 2)².
- [MSS-remus] Fossen's Marine Systems Simulator, remus100.m: the linear surge and roll
  damping recipes that the presets use (docs/vehicles.md, E1 and E3).
"""

import math
from dataclasses import dataclass

import numpy as np

G = 9.81  # m/s², as the presets
NU_SEAWATER = 1.19e-6  # m²/s, kinematic viscosity of sea water at 15 °C (ITTC)
CD_CYLINDER = 1.1  # [H] cross-flow drag of a circular cylinder, as [P]
CD_FIN = 0.56  # [P] cross-flow drag coefficient of a fin (flat plate of low aspect ratio)
CLA_EMPIRICAL = 0.9  # [P] the empirical factor a of the fin lift slope (Hoerner)


def _trapezoid(y, x):
    return float(np.sum((y[1:] + y[:-1]) * np.diff(x)) / 2.0)


# ---------------------------------------------------------------- the prolate spheroid

def _t_of_e(e):
    """T(e) = (artanh e - e) / e³ (so that the sphere e -> 0 has no cancellation): the series
    Σ_{k>=1} e^(2k-2) / (2k+1) for e < 0.1, the closed form above it."""
    if e < 0.1:
        return sum(e ** (2 * k - 2) / (2 * k + 1) for k in range(1, 40))
    return (math.atanh(e) - e) / e ** 3


def lamb_k_factors(length, diameter):
    """Lamb's k-factors of a prolate spheroid of semi-axes a = length/2 >= b = diameter/2
    ([Lamb] §373; [F21]): with the eccentricity e = sqrt(1 - (b/a)²),

        α0 = 2 (1 - e²) (artanh e - e) / e³,   β0 = 1/e² - (1 - e²) artanh(e) / e³,
        k1 = α0 / (2 - α0),   k2 = β0 / (2 - β0),
        k' = e⁴ (β0 - α0) / ((2 - e²) (2e² - (2 - e²)(β0 - α0))).

    Returns (k1, k2, k'): the axial and transverse added mass over the displaced mass, and
    the pitch/yaw added inertia over the displaced fluid's moment of inertia. A sphere
    (length = diameter) gives (0.5, 0.5, 0)."""
    a, b = length / 2.0, diameter / 2.0
    if not (a >= b > 0):
        raise ValueError(f"a prolate spheroid needs length >= diameter > 0, got {length}, "
                         f"{diameter}")
    e = math.sqrt(max(0.0, 1.0 - (b / a) ** 2))
    T = _t_of_e(e)
    alpha0 = 2.0 * (1.0 - e * e) * T
    beta0 = 1.0 - (1.0 - e * e) * T  # = 1/e² - (1 - e²) artanh(e)/e³
    k1 = alpha0 / (2.0 - alpha0)
    k2 = beta0 / (2.0 - beta0)
    d = beta0 - alpha0  # = 1 - 3 (1 - e²) T, O(e²) near the sphere
    den = (2.0 - e * e) * (2.0 * e * e - (2.0 - e * e) * d)
    kp = 0.0 if e == 0.0 else e ** 4 * d / den
    return k1, k2, kp


def spheroid_added_mass(length, diameter, rho):
    """[Lamb] added mass of the spheroid of the hull's length and diameter:
    X_udot = -k1 m_f, Y_vdot = Z_wdot = -k2 m_f, M_qdot = N_rdot = -k' I_f, K_pdot = 0, with
    m_f = (4/3) π ρ a b² the displaced mass and I_f = (4/15) π ρ a b² (a² + b²) its moment of
    inertia about a transverse axis. Returns a dict of the derivatives (kg, kg m²)."""
    a, b = length / 2.0, diameter / 2.0
    k1, k2, kp = lamb_k_factors(length, diameter)
    m_f = 4.0 / 3.0 * math.pi * rho * a * b * b
    I_f = 4.0 / 15.0 * math.pi * rho * a * b * b * (a * a + b * b)
    return {"X_udot": -k1 * m_f, "Y_vdot": -k2 * m_f, "Z_wdot": -k2 * m_f, "K_pdot": 0.0,
            "M_qdot": -kp * I_f, "N_rdot": -kp * I_f, "Z_qdot": 0.0, "M_wdot": 0.0,
            "Y_rdot": 0.0, "N_vdot": 0.0, "k1": k1, "k2": k2, "k_prime": kp,
            "displaced_mass": m_f}


# ---------------------------------------------------------------- the Myring hull

@dataclass(frozen=True)
class Hull:
    """A Myring hull [Myring]: a nose of length ``nose_m`` (exponent ``nose_n``), a cylinder
    of diameter ``diameter_m``, a tail of length ``tail_m`` closing to a point at half-angle
    ``tail_angle_rad``; total ``length_m``. ``spheroid``: the prolate spheroid of the same
    length and diameter instead."""

    length_m: float
    diameter_m: float
    nose_m: float
    tail_m: float
    nose_n: float = 2.0
    tail_angle_rad: float = math.radians(25.0)
    spheroid: bool = False

    def radius(self, xi):
        """R(ξ), ξ measured aft from the nose tip (m)."""
        xi = np.asarray(xi, dtype=float)
        L, d = self.length_m, self.diameter_m
        if self.spheroid:
            s = np.clip(1.0 - ((xi - L / 2) / (L / 2)) ** 2, 0.0, None)
            return d / 2 * np.sqrt(s)
        a, c, n, t = self.nose_m, self.tail_m, self.nose_n, math.tan(self.tail_angle_rad)
        b = L - a - c
        nose = d / 2 * np.clip(1.0 - ((xi - a) / a) ** 2, 0.0, None) ** (1.0 / n)
        s = xi - a - b
        tail = d / 2 - (3 * d / (2 * c * c) - t / c) * s * s + (d / c ** 3 - t / (c * c)) * s ** 3
        return np.where(xi < a, nose, np.where(xi <= a + b, d / 2, np.clip(tail, 0.0, None)))

    def stations(self, n=4001):
        """ξ from the nose and R(ξ) on ``n`` stations."""
        xi = np.linspace(0.0, self.length_m, n)
        return xi, self.radius(xi)

    def volume(self):
        xi, R = self.stations()
        return _trapezoid(math.pi * R * R, xi)

    def centre_of_buoyancy(self):
        """ξ_B, the centroid of the displaced volume, from the nose (m)."""
        xi, R = self.stations()
        return _trapezoid(xi * R * R, xi) / _trapezoid(R * R, xi)

    def planform_area(self):
        xi, R = self.stations()
        return _trapezoid(2.0 * R, xi)


def default_hull(length, diameter, nose_m=None, tail_m=None):
    """The Myring hull used when only length and diameter are known: a nose 1.0 D long
    (n = 2), a tail 2.83 D long closing at 25°: the proportions of the REMUS 100 hull
    ([P]'s Myring parameters: nose 0.191 m, tail 0.541 m, d = 0.191 m, θ = 0.436 rad; its nose
    and tail truncations, 1.7 cm and 3.7 cm, are not modelled). A hull shorter than 3.83 D gets its
    nose and tail scaled into its length."""
    a = diameter if nose_m is None else nose_m
    c = 2.83 * diameter if tail_m is None else tail_m
    if a + c > length:
        k = length / (a + c)
        a, c = a * k, c * k
    return Hull(length, diameter, a, c)


# ---------------------------------------------------------------- the fins

@dataclass(frozen=True)
class Fins:
    """A cruciform set of fins (two planes, rudder and stern planes, 2 fins each).
    ``area_m2``: the planform area of one plane (its 2 fins together, [P]'s S_fin);
    ``x_from_nose_m``: their centre of pressure; ``tip_radius_m``: the fins' tip from the axis
    ([P]'s a_fin); ``chord_m``; ``aspect_ratio``: the effective aspect ratio ([P]'s AR_e);
    ``max_angle_deg``: the deflection limit."""

    area_m2: float
    x_from_nose_m: float
    tip_radius_m: float
    chord_m: float
    aspect_ratio: float = 2.21
    max_angle_deg: float = 20.0


def default_fins(length, diameter):
    """Fins scaled from REMUS 100 ([P], as reimplemented in the Ariza script that
    docs/vehicles.md cites: S_fin = 6.65e-3 m² = 0.0262 l d, centre of pressure
    at 0.939 l from the nose (x_fin = -0.638 m from the CB at 0.611 m), chord 0.074 m =
    0.0556 l, tip radius 0.131 m = 1.37 d/2, AR_e = 2.21; 20° limit as [MSS-remus])."""
    return Fins(area_m2=0.0262 * length * diameter, x_from_nose_m=0.939 * length,
                tip_radius_m=1.37 * diameter / 2, chord_m=0.0556 * length)


def fin_lift_slope(aspect_ratio):
    """[P] (after Hoerner): C_Lα = [1/(2 a π) + 1/(π AR_e)]⁻¹ per radian, a = 0.9."""
    return 1.0 / (1.0 / (2.0 * CLA_EMPIRICAL * math.pi) + 1.0 / (math.pi * aspect_ratio))


# ---------------------------------------------------------------- the coefficients

def strip_added_mass(hull, rho, fins=None):
    """[P] slender-body strip theory about the CB (x = ξ_B - ξ, forward positive):
    m_a(x) = ρ π R(x)² (a circle's 2-D added mass) on the hull, and over the fins' chord
    ρ π (a_fin² - R² + R⁴/a_fin²) (a circle with two fins of tip radius a_fin);
    Y_vdot = Z_wdot = -∫ m_a dx, M_qdot = N_rdot = -∫ x² m_a dx,
    K_pdot = -∫ (2/π) ρ a_fin⁴ dx over the chord (the cruciform fins; the hull adds none).
    X_udot is not a strip quantity: [Lamb]'s -k1 m_f of the spheroid of the same length and
    diameter (the value [P] lists for REMUS 100; k1 times the Myring hull's own displaced
    mass would be 20 % larger there)."""
    xi, R = hull.stations()
    x = hull.centre_of_buoyancy() - xi
    ma = rho * math.pi * R * R
    kp = 0.0
    if fins is not None:
        on = np.abs(xi - fins.x_from_nose_m) <= fins.chord_m / 2
        a2 = fins.tip_radius_m ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            ma = np.where(on, rho * math.pi * (a2 - R * R + R ** 4 / a2), ma)
        kp = -2.0 / math.pi * rho * fins.tip_radius_m ** 4 * fins.chord_m
    sph = spheroid_added_mass(hull.length_m, hull.diameter_m, rho)
    Yv = -_trapezoid(ma, xi)
    Mq = -_trapezoid(x * x * ma, xi)
    Zq = _trapezoid(x * ma, xi)  # Z_qdot = M_wdot = ∫ x m_a dx, Y_rdot = N_vdot = -∫ x m_a dx
    return {"X_udot": sph["X_udot"], "Y_vdot": Yv, "Z_wdot": Yv, "K_pdot": kp,
            "M_qdot": Mq, "N_rdot": Mq, "Z_qdot": Zq, "M_wdot": Zq, "Y_rdot": -Zq,
            "N_vdot": -Zq, "k1": sph["k1"], "displaced_mass": sph["displaced_mass"]}


def rigid_body_inertia(hull, mass):
    """The mass spread uniformly over the hull's volume (density m/V; the vehicle's real
    distribution is unknown): I_xx = (m/V) ∫ (π/2) R⁴ dx, I_yy = I_zz = (m/V) ∫ π R²
    (R²/4 + x²) dx about the CB (a solid of revolution, disc by disc)."""
    xi, R = hull.stations()
    x = hull.centre_of_buoyancy() - xi
    dens = mass / hull.volume()
    Ixx = dens * _trapezoid(math.pi / 2 * R ** 4, xi)
    Iyy = dens * _trapezoid(math.pi * R * R * (R * R / 4 + x * x), xi)
    return Ixx, Iyy, Iyy


def skin_friction(speed, length, nu=NU_SEAWATER):
    """[ITTC57] C_f = 0.075 / (log10 Re - 2)², Re = U L / ν."""
    re = speed * length / nu
    return 0.075 / (math.log10(re) - 2.0) ** 2, re


def axial_drag(hull, rho, speed, nu=NU_SEAWATER):
    """[P] after [H]: X_u|u| = -½ ρ C_d A_f with A_f = π d²/4 and
    C_d = C_f π A_p / A_f (1 + 60 (d/l)³ + 0.0025 l/d), A_p = l d, C_f from [ITTC57] at U.
    Returns (X_u|u|, C_d, C_f, Re)."""
    l, d = hull.length_m, hull.diameter_m
    Af, Ap = math.pi * d * d / 4, l * d
    cf, re = skin_friction(speed, l, nu)
    cd = cf * math.pi * Ap / Af * (1.0 + 60.0 * (d / l) ** 3 + 0.0025 * l / d)
    return -0.5 * rho * cd * Af, cd, cf, re


def crossflow_drag(hull, rho, fins=None):
    """Cross-flow drag, strips of the hull ([P], [H]: C_dc = 1.1 on the local diameter 2R)
    plus the fins of one plane (C_df = 0.56 on S_fin at x_fin): for a sway v (heave w), a
    yaw (pitch) rate r (q) the local cross-flow is v + x r (w - x q):

        Y_v|v| = Z_w|w| = -½ ρ (C_dc ∫ 2R dx + C_df S_fin),
        N_r|r| = M_q|q| = -½ ρ (C_dc ∫ 2R |x|³ dx + C_df S_fin |x_fin|³),
        K_p|p| = -ρ C_df S_fin r_f³: each of the 4 fins (S_fin/2) at its mid-span radius r_f.

    (the same strip integrals as the NPS AUV II preset's; docs/vehicles.md)."""
    xi, R = hull.stations()
    x = hull.centre_of_buoyancy() - xi
    yv = 0.5 * rho * CD_CYLINDER * _trapezoid(2 * R, xi)
    nr = 0.5 * rho * CD_CYLINDER * _trapezoid(2 * R * np.abs(x) ** 3, xi)
    kp = 0.0
    if fins is not None:
        xf = hull.centre_of_buoyancy() - fins.x_from_nose_m
        yv += 0.5 * rho * CD_FIN * fins.area_m2
        nr += 0.5 * rho * CD_FIN * fins.area_m2 * abs(xf) ** 3
        rf = 0.5 * (fins.tip_radius_m + float(hull.radius(fins.x_from_nose_m)))
        kp = rho * CD_FIN * fins.area_m2 * rf ** 3
    return {"Y_v|v|": -yv, "Z_w|w|": -yv, "M_q|q|": -nr, "N_r|r|": -nr, "K_p|p|": -kp}


def body_lift(hull, rho):
    """[P] after [H]: Y_uv,body = Z_uw,body = -½ ρ d² C_ydβ, C_ydβ = 0.003 (l/d) per degree
    (x 180/π per radian)."""
    c = 0.003 * hull.length_m / hull.diameter_m * 180.0 / math.pi
    return -0.5 * rho * hull.diameter_m ** 2 * c, c


def body_lift_centre(hull):
    """[P] after [H]: the body lift acts at 0.65 l from the nose; x_cp from the CB (m)."""
    return hull.centre_of_buoyancy() - 0.65 * hull.length_m


def fin_coefficients(hull, rho, fins):
    """[P]: one plane's lift ½ ρ C_Lα S_fin δ u² at the centre of pressure x_fin (from the
    CB, negative aft): Y_uuδr = -Z_uuδs = ½ ρ C_Lα S_fin, N_uuδr = M_uuδs = -½ ρ C_Lα S_fin
    |x_fin| (a tail fin), the fin lift in sway/heave Y_uv,fin = Z_uw,fin = -½ ρ C_Lα S_fin,
    and its damping moment M_uq,fin = N_ur,fin = -½ ρ C_Lα S_fin x_fin²."""
    cla = fin_lift_slope(fins.aspect_ratio)
    xf = hull.centre_of_buoyancy() - fins.x_from_nose_m
    lift = 0.5 * rho * cla * fins.area_m2
    return {"C_Lalpha": cla, "x_fin": xf, "Y_uu_dr": lift, "Z_uu_ds": -lift,
            "N_uu_dr": lift * xf, "M_uu_ds": lift * xf, "Y_uv_fin": -lift,
            "M_uq_fin": -lift * xf * xf}


@dataclass(frozen=True)
class Estimate:
    """Every number of a vehicle file, each with its formula and source (``notes``)."""

    values: dict
    notes: dict
    inputs: dict


def estimate(length, diameter, mass, speed=2.0, rho=1025.0, hull=None, fins=None,
             added_mass="strip", cg_below_cb=None, top_speed=None):
    """The coefficients of model (2) for a torpedo AUV of ``length`` (m), ``diameter`` (m)
    and ``mass`` (kg), evaluated at the cruise speed ``speed`` (m/s; lift terms scale with
    it). ``hull``: a Hull (default ``default_hull``); ``fins``: Fins (default
    ``default_fins``); ``added_mass``: "strip" ([P]) or "spheroid" ([Lamb]);
    ``cg_below_cb``: z_G (m, default 0.1 d, REMUS 100's 0.0196 m = 0.103 d in [P]);
    ``top_speed``: the speed the thrust limit holds (default 1.25 x speed, as the presets'
    2.5 m/s for 2 m/s)."""
    for name, v in (("length", length), ("diameter", diameter), ("mass", mass),
                    ("speed", speed), ("rho", rho)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
    if diameter >= length:
        raise ValueError(f"diameter: must be below the length {length:g} m (a slender hull), "
                         f"got {diameter:g} m")
    hull = default_hull(length, diameter) if hull is None else hull
    fins = default_fins(length, diameter) if fins is None else fins
    zg = 0.1 * diameter if cg_below_cb is None else cg_below_cb
    top = 1.25 * speed if top_speed is None else top_speed
    U = speed
    v, n = {}, {}
    V = hull.volume()
    v["volume_m3"], n["volume_m3"] = V, "∫ π R(x)² dx over the hull profile"
    v["displaced_kg"], n["displaced_kg"] = rho * V, "ρ V"
    if added_mass == "spheroid":
        am = spheroid_added_mass(length, diameter, rho)
        how = (f"[Lamb] spheroid of the same l and d: k1 = {am['k1']:.5f}, k2 = {am['k2']:.5f}, "
               f"k' = {am['k_prime']:.5f} of its displaced mass {am['displaced_mass']:.4g} kg "
               "(and inertia)")
        for k in ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot"):
            n[k] = how
        n["K_pdot"] = "[Lamb] a spheroid has no roll added inertia"
    else:
        am = strip_added_mass(hull, rho, fins)
        n["X_udot"] = (f"-k1 m_f, k1 = {am['k1']:.5f}, m_f = {am['displaced_mass']:.4g} kg: the "
                       "spheroid of the same l and d [Lamb]")
        n["Y_vdot"] = n["Z_wdot"] = ("-∫ m_a dx, m_a = ρπR² (hull), ρπ(a_fin² - R² + "
                                     "R⁴/a_fin²) (fin chord) [P] strip theory")
        n["M_qdot"] = n["N_rdot"] = "-∫ x² m_a dx about the CB [P] strip theory"
        n["K_pdot"] = "-(2/π) ρ a_fin⁴ c_fin (the cruciform fins) [P]"
    for k in ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot", "Z_qdot", "M_wdot",
              "Y_rdot", "N_vdot"):
        v[k] = am[k]
    n["Z_qdot"] = n["M_wdot"] = "∫ x m_a dx (strips; 0 for the spheroid)"
    n["Y_rdot"] = n["N_vdot"] = "-∫ x m_a dx (strips; 0 for the spheroid)"
    Ixx, Iyy, Izz = rigid_body_inertia(hull, mass)
    v["Ixx"], v["Iyy"], v["Izz"] = Ixx, Iyy, Izz
    n["Ixx"] = n["Iyy"] = n["Izz"] = (f"the mass spread uniformly over the hull volume "
                                      f"(ASSUMED; density {mass / V:.0f} kg/m³), about the CB")
    xuu, cd, cf, re = axial_drag(hull, rho, U)
    v["X_u|u|"] = xuu
    n["X_u|u|"] = (f"-½ρ C_d π d²/4, C_d = C_f π l d/(π d²/4) (1 + 60 (d/l)³ + 0.0025 l/d) = "
                   f"{cd:.4f} [P, H], C_f = {cf:.5f} at Re = {re:.3g} [ITTC57]")
    cross = crossflow_drag(hull, rho, fins)
    v.update(cross)
    n["Y_v|v|"] = n["Z_w|w|"] = ("-½ρ (1.1 ∫ 2R dx + 0.56 S_fin): cylinder cross-flow C_dc = 1.1 "
                                 "[H], fin C_df = 0.56 [P]")
    n["M_q|q|"] = n["N_r|r|"] = "-½ρ (1.1 ∫ 2R |x|³ dx + 0.56 S_fin |x_fin|³) (strips)"
    n["K_p|p|"] = "-ρ 0.56 S_fin r_f³: 4 fins of S_fin/2 at mid-span radius r_f (no hull term)"
    ybody, cyb = body_lift(hull, rho)
    fc = fin_coefficients(hull, rho, fins)
    v.update(fc)
    v["Y_uv_body"] = ybody
    n["Y_uv_body"] = f"-½ρ d² C_ydβ, C_ydβ = 0.003 (l/d) per deg = {cyb:.4f}/rad [P, H]"
    v["Y_uv"] = ybody + fc["Y_uv_fin"]
    xcp, xf = body_lift_centre(hull), fc["x_fin"]
    v["x_cp"] = xcp
    # lift moments (without the Munk moment, which C_A adds): M = -x F_z, N = x F_y
    v["M_uw_lift"] = -xcp * ybody - xf * fc["Y_uv_fin"]
    v["N_uv_lift"] = xcp * ybody + xf * fc["Y_uv_fin"]
    v["Y_ur_fin"] = xf * fc["Y_uv_fin"]  # the fin sees v + x_fin r
    v["Z_uq_fin"] = -xf * fc["Y_uv_fin"]  # and w - x_fin q
    # Prestero's combined coefficients: these plus the added-mass (Munk, Coriolis) terms
    v["M_uw"] = v["M_uw_lift"] - (v["Z_wdot"] - v["X_udot"])
    v["N_uv"] = v["N_uv_lift"] - (v["X_udot"] - v["Y_vdot"])
    v["Y_ur"] = v["Y_ur_fin"] + v["X_udot"]
    v["M_uq"] = fc["M_uq_fin"] - v["Z_qdot"]
    n["Y_uv"] = "Y_uv,body + Y_uv,fin (= -½ρ C_Lα S_fin): body and fin lift [P]"
    n["C_Lalpha"] = f"[1/(2·0.9π) + 1/(π AR_e)]⁻¹, AR_e = {fins.aspect_ratio:g} [P]"
    n["x_fin"] = "ξ_B - ξ_fin: the fins' centre of pressure from the CB (negative aft)"
    n["Y_uu_dr"] = "½ρ C_Lα S_fin (one plane of fins) [P]"
    n["Z_uu_ds"] = "-½ρ C_Lα S_fin [P]"
    n["M_uu_ds"] = n["N_uu_dr"] = "½ρ C_Lα S_fin x_fin [P]"
    n["M_uq_fin"] = "-½ρ C_Lα S_fin x_fin² (the fins' lift as pitch/yaw damping) [P]"
    n["Y_uv_fin"] = "-½ρ C_Lα S_fin [P]"
    # model (2): the diagonal magnitudes at U
    m_u, m_v, m_w = mass - v["X_udot"], mass - v["Y_vdot"], mass - v["Z_wdot"]
    Jxx, Jyy, Jzz = Ixx - v["K_pdot"], Iyy - v["M_qdot"], Izz - v["N_rdot"]
    v["mass_matrix_kg"], v["inertia_kgm2"] = [m_u, m_v, m_w], [Jxx, Jyy, Jzz]
    W = mass * G
    omega_roll = math.sqrt(W * zg / Jxx)
    Xu = m_u / 20.0 * math.exp(-3.0 * U)
    Kp = 2 * 0.3 * omega_roll * Jxx
    lin = [Xu, -v["Y_uv"] * U, -v["Y_uv"] * U, Kp, -v["M_uq_fin"] * U, -v["M_uq_fin"] * U]
    quad = [-xuu, -cross["Y_v|v|"], -cross["Z_w|w|"], -cross["K_p|p|"], -cross["M_q|q|"],
            -cross["N_r|r|"]]
    v["linear_damping"], v["quadratic_damping"] = lin, quad
    v["weight_N"] = W
    v["zg_m"] = zg
    v["omega_roll"] = omega_roll
    dmax = math.radians(fins.max_angle_deg)
    fmax = Xu * top + -xuu * top * top
    tq = abs(fc["M_uu_ds"]) * U * U * dmax
    tp = abs(fc["Z_uu_ds"]) * U * U * dmax * diameter / 2
    v["max_force_N"], v["max_torque_Nm"] = fmax, [tp, tq, tq]
    v["top_speed"] = top
    v["r_min_14"] = m_u * U / min(lin[1], lin[2])
    inputs = {"length_m": length, "diameter_m": diameter, "mass_kg": mass, "speed_mps": U,
              "rho_kgm3": rho, "added_mass": added_mass, "hull": hull, "fins": fins,
              "cg_below_cb_m": zg, "top_speed_mps": top}
    return Estimate(v, n, inputs)


def _g(x, digits=5):
    """A number as TOML (5 significant digits, exact enough for estimates)."""
    return float(f"{x:.{digits}g}")


def _vec(xs):
    return "[" + ", ".join(repr(_g(x)) for x in xs) + "]"


def vehicle_toml(est, name="my-auv", command=""):
    """The vehicle file of ``est`` in the presets' format (src/usbl_homing/vehicles), every
    number with its formula and source in a comment. Magnitudes (positive) as model (2)
    takes them; the derivatives themselves (signed) in the comments."""
    v, n, i = est.values, est.notes, est.inputs
    h, f = i["hull"], i["fins"]
    U = i["speed_mps"]
    zg = i["cg_below_cb_m"]
    shape = ("prolate spheroid" if h.spheroid else
             f"Myring hull: nose {h.nose_m:.4g} m (n = {h.nose_n:g}), cylinder "
             f"{h.length_m - h.nose_m - h.tail_m:.4g} m, tail {h.tail_m:.4g} m at "
             f"{math.degrees(h.tail_angle_rad):g} deg")
    am = "spheroid ([Lamb] k-factors)" if i["added_mass"] == "spheroid" else "strip theory [P]"
    L = []
    w = L.append
    w(f"# {name}: model (2) of Batista, Silvestre & Oliveira (2009) estimated from the hull by")
    w(f"# `usbl-homing vehicle{(' ' + command) if command else ''}`")
    w("# (usbl_homing.hull; docs/vehicles.md, \"A vehicle from its hull\"). Every number is an")
    w("# ESTIMATE from length, diameter and mass; replace any you have measured. Sources:")
    w("#  [Lamb] Lamb, Hydrodynamics 1932, §373 (prolate spheroid k-factors); [Myring] Myring 1976")
    w("#  (hull profile); [P] Prestero 2001, MIT/WHOI MSc thesis, ch. 4 (coefficients from the")
    w("#  geometry); [H] Hoerner, Fluid-Dynamic Drag 1965 / Lift 1985; [ITTC57] friction line;")
    w("#  [MSS-remus] Fossen's MSS remus100.m (linear surge and roll damping recipes).")
    w("# Axes at the centre of buoyancy, x forward, z down; derivatives signed as the sources")
    w("# give them, the model's entries stored as magnitudes (the presets' convention).")
    w(f"# Inputs: l = {i['length_m']:g} m, d = {i['diameter_m']:g} m, m = {i['mass_kg']:g} kg, "
      f"U = {U:g} m/s, rho = {i['rho_kgm3']:g} kg/m^3;")
    w(f"# {shape}; volume {v['volume_m3']:.5g} m^3 (displaces {v['displaced_kg']:.4g} kg);")
    w(f"# fins: S_fin = {f.area_m2:.4g} m^2 per plane, centre of pressure {f.x_from_nose_m:.4g} m "
      f"from the nose (x_fin = {v['x_fin']:.4g} m), chord {f.chord_m:.4g} m, tip radius "
      f"{f.tip_radius_m:.4g} m, AR_e {f.aspect_ratio:g}, limit {f.max_angle_deg:g} deg.")
    w(f'name = "{name}"')
    w(f'description = "estimated from the hull: l = {i["length_m"]:g} m, d = '
      f'{i["diameter_m"]:g} m, m = {i["mass_kg"]:g} kg, at {U:g} m/s (usbl-homing vehicle)"')
    w(f"length_m = {_g(i['length_m'])!r}                  # m; given")
    w(f"mass_kg = {_g(i['mass_kg'])!r}                   # kg; given")
    w("")
    w("[source]")
    w('citation = "Estimated by usbl-homing vehicle (usbl_homing.hull): Lamb, Hydrodynamics '
      '(1932) 373; Myring, Aeronautical Quarterly 27(3) 1976; Prestero, MSc thesis MIT/WHOI '
      '2001, ch. 4; Hoerner, Fluid-Dynamic Drag (1965) and Lift (1985); ITTC 1957; Fossen, '
      'MSS remus100.m."')
    w(f'notes = "Added mass by {am}; rigid-body inertia of the mass spread uniformly over the '
      f'hull (assumed); damping: Hoerner axial drag with ITTC 1957 friction, cross-flow drag '
      f'C_dc = 1.1, C_df = 0.56, body and fin lift at U = {U:g} m/s; z_G, surge and roll '
      f'linear damping and the limits are assumptions (see the comments)."')
    w("")
    w("[model]")
    w("# M = M_RB + M_A: rigid_body_mass_kg = m; added_mass_kg = -[X_udot, Y_vdot, Z_wdot]")
    for k in ("X_udot", "Y_vdot", "Z_wdot"):
        w(f"# {k} = {v[k]:.5g} kg: {n[k]}")
    w(f"rigid_body_mass_kg = {_vec([i['mass_kg']] * 3)}   # m, given")
    w(f"added_mass_kg = {_vec([-v['X_udot'], -v['Y_vdot'], -v['Z_wdot']])}   # -[X_udot, Y_vdot, "
      "Z_wdot] above")
    w("# J = I_RB + J_A; I_RB: " + n["Ixx"])
    for k in ("K_pdot", "M_qdot", "N_rdot"):
        w(f"# {k} = {v[k]:.5g} kg m^2/rad: {n[k]}")
    w(f"rigid_body_inertia_kgm2 = {_vec([v['Ixx'], v['Iyy'], v['Izz']])}   # [Ixx, Iyy, Izz], "
      "uniform density (ASSUMED)")
    w(f"added_inertia_kgm2 = {_vec([-v['K_pdot'], -v['M_qdot'], -v['N_rdot']])}   # -[K_pdot, "
      "M_qdot, N_rdot] above")
    lin, quad = v["linear_damping"], v["quadratic_damping"]
    w("# [X_u, Y_v, Z_w, K_p, M_q, N_r], N s/m and N m s/rad, at U (lift terms scale with u)")
    w(f"# X_u = (m_u/20 s) exp(-3U) = {lin[0]:.4g}   (ASSUMED: [MSS-remus] recipe, as the "
      "presets)")
    w(f"# Y_v = Z_w = -Y_uv U, Y_uv = {v['Y_uv']:.4g} kg/m = body {v['Y_uv_body']:.4g} "
      f"({n['Y_uv_body']}) + fins {v['Y_uv_fin']:.4g} ({n['Y_uv_fin']})")
    w(f"# K_p = 2 zeta omega Jxx, zeta = 0.3, omega = sqrt(W z_G/Jxx) = {v['omega_roll']:.4g} "
      f"rad/s, z_G = {zg:.4g} m (ASSUMED: [MSS-remus] recipe; z_G given or 0.1 d)")
    w(f"# M_q = N_r = -M_uq,fin U, M_uq,fin = {v['M_uq_fin']:.4g} kg m/rad: {n['M_uq_fin']}")
    w(f"linear_damping = {_vec(lin)}   # the formulas above")
    w("# [X_|u|u, Y_|v|v, Z_|w|w, K_|p|p, M_|q|q, N_|r|r], N s^2/m^2 and N m s^2/rad^2")
    w(f"# X_u|u| = {v['X_u|u|']:.4g} kg/m: {n['X_u|u|']}")
    w(f"# Y_v|v| = Z_w|w| = {v['Y_v|v|']:.4g} kg/m: {n['Y_v|v|']}")
    w(f"# K_p|p| = {v['K_p|p|']:.4g} kg m^2/rad^2: {n['K_p|p|']}")
    w(f"# M_q|q| = N_r|r| = {v['M_q|q|']:.4g} kg m^2/rad^2: {n['M_q|q|']}")
    w(f"quadratic_damping = {_vec(quad)}   # -[X_u|u|, Y_v|v|, ...] above")
    w(f"weight_N = {_g(v['weight_N'])!r}                # N; m g, g = {G}")
    w(f"buoyancy_N = {_g(v['weight_N'])!r}              # N; set = W (neutral, the paper's "
      f"assumption); the hull's rho g V would be {v['displaced_kg'] * G:.4g} N")
    w(f"center_of_buoyancy_m = {_vec([0.0, 0.0, -zg])}   # m; r_B = [0, 0, -z_G], z_G "
      f"ASSUMED (0.1 d unless given; REMUS 100: 0.103 d [P])")
    w("")
    w("[actuators]")
    w(f"max_force_N = {_g(v['max_force_N'])!r}            # N; X_u V + X_uu V^2 at "
      f"V = {v['top_speed']:g} m/s: holds that speed in this model (ASSUMED top speed)")
    w(f"# [tau_p, tau_q, tau_r]: |M_uuds| U^2 delta_max (pitch, yaw; M_uuds = {v['M_uu_ds']:.4g} "
      f"kg/rad, {n['M_uu_ds']}), delta_max = {f.max_angle_deg:g} deg;")
    w(f"# roll: |Z_uuds| U^2 delta_max d/2 (stern planes deflected differentially, arm = hull "
      f"radius; ASSUMED, as the presets), Z_uuds = {v['Z_uu_ds']:.4g} kg/(m rad)")
    w(f"max_torque_Nm = {_vec(v['max_torque_Nm'])}   # the formulas above (ESTIMATES)")
    w(f'basis = "thrust: drag at {v["top_speed"]:g} m/s; pitch/yaw: fin moment at '
      f'{f.max_angle_deg:g} deg and U = {U:g} m/s; roll: differential stern planes times the '
      f'hull radius (estimates)"')
    L += _full_toml(est)
    return "\n".join(L) + "\n"


def _full_toml(est):
    """The [full] tables (plant.model = "full", actuators.model = "fins"): the same estimates
    as signed SI derivatives about the CB. The derivatives hold lift and drag only, so the
    plant adds the added-mass Coriolis and Munk terms from M_A (added_mass_coriolis = true)."""
    v, i = est.values, est.inputs
    f, d = i["fins"], i["diameter_m"]
    L = []
    w = L.append
    w("")
    w("# " + "-" * 93)
    w("# The complete 6-DOF model (plant.model = \"full\"), from the same estimates, signed, SI,")
    w("# about the CB. Lift and drag only: the plant adds the added-mass Coriolis and Munk terms")
    w("# from M_A (added_mass_coriolis = true). docs/vehicles.md, \"Full model\".")
    w("[full]")
    w('citation = "usbl-homing vehicle (usbl_homing.hull): estimates from the hull, see [model]"')
    w('units = "SI"')
    w(f"gravity_mps2 = {G}")
    w(f"weight_N = {_g(v['weight_N'])!r}                # m g")
    w(f"buoyancy_N = {_g(v['weight_N'])!r}              # = W, as in [model]")
    w(f"inertia_kgm2 = {_vec([v['Ixx'], v['Iyy'], v['Izz']])}   # uniform density (ASSUMED), "
      "about the CB")
    w("products_of_inertia_kgm2 = [0.0, 0.0, 0.0]          # a solid of revolution")
    w(f"center_of_gravity_m = {_vec([0.0, 0.0, i['cg_below_cb_m']])}   # z_G ASSUMED, as [model]")
    w("center_of_buoyancy_m = [0.0, 0.0, 0.0]              # origin at the CB")
    w("added_mass_coriolis = true")
    w("")
    w("[full.added_mass]                  # as [model]; the cross terms by strips, ∫ x m_a dx")
    for k in ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot", "Y_rdot", "N_vdot",
              "Z_qdot", "M_wdot"):
        w(f"{k} = {_g(v[k])!r}")
    w("")
    w("[full.derivatives]                 # kg/m, kg/rad, kg m/rad, kg m^2/rad^2 (as [P])")
    w(f"X_u = {_g(-v['linear_damping'][0])!r}                 # -X_u of [model] (ASSUMED recipe)")
    w(f"\"X_u|u|\" = {_g(v['X_u|u|'])!r}             # axial drag, [model]")
    for k in ("Y_v|v|", "Z_w|w|", "M_q|q|", "N_r|r|", "K_p|p|"):
        w(f"\"{k}\" = {_g(v[k])!r}           # cross-flow drag, [model]")
    w(f"K_p = {_g(-v['linear_damping'][3])!r}                 # -K_p of [model] (ASSUMED recipe)")
    w(f"Y_uv = {_g(v['Y_uv'])!r}                # body + fin lift, [model]")
    w(f"Z_uw = {_g(v['Y_uv'])!r}")
    w(f"M_uw = {_g(v['M_uw_lift'])!r}           # -x_cp Z_uw,body - x_fin Z_uw,fin; body lift at "
      f"x_cp = 0.65 l from the nose ({v['x_cp']:.4g} m) [P, H]")
    w(f"N_uv = {_g(v['N_uv_lift'])!r}           # x_cp Y_uv,body + x_fin Y_uv,fin")
    w(f"Y_ur = {_g(v['Y_ur_fin'])!r}            # x_fin Y_uv,fin: the fins see v + x_fin r")
    w(f"Z_uq = {_g(v['Z_uq_fin'])!r}            # -x_fin Z_uw,fin: and w - x_fin q")
    w(f"M_uq = {_g(v['M_uq_fin'])!r}            # x_fin^2 Z_uw,fin, [model]")
    w(f"N_ur = {_g(v['M_uq_fin'])!r}            # x_fin^2 Y_uv,fin")
    w("# (the quadratic cross terms Y_r|r|, Z_q|q|, M_w|w|, N_v|v| of a fore-aft asymmetric")
    w("#  hull are left out: they are small for a torpedo, 0.6-3 in [P]'s REMUS table)")
    w("")
    w("[full.fins]")
    w(f"max_angle_deg = {_g(f.max_angle_deg)!r}")
    w("max_rate_degps = 30.0              # ASSUMED, as the presets")
    w("pitch_gang = 0.0                   # stern planes only")
    w("")
    w("[full.fins.coefficients]           # channels r rudder, s stern planes, d roll")
    w(f"Y_uu_dr = {_g(v['Y_uu_dr'])!r}            # ½ρ C_Lα S_fin [P]")
    w(f"N_uu_dr = {_g(v['N_uu_dr'])!r}            # x_fin Y_uu_dr")
    w(f"Z_uu_ds = {_g(v['Z_uu_ds'])!r}")
    w(f"M_uu_ds = {_g(v['M_uu_ds'])!r}            # -x_fin Z_uu_ds")
    w(f"K_uu_dd = {_g(abs(v['Z_uu_ds']) * d / 2)!r}            # ASSUMED: |Z_uu_ds| x d/2, "
      "stern planes differential (as max_torque_Nm[0])")
    w("")
    w("[full.propeller]")
    w('model = "thrust"')
    w(f"max_thrust_N = {_g(v['max_force_N'])!r}         # as [actuators] max_force_N")
    w("torque_per_thrust_m = 0.0          # ASSUMED: no propeller roll torque (REMUS 100: -0.14 m)")
    return L
