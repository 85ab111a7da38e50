"""The full 6-DOF truth plant and its fin / propeller actuators (issue 14).

The law keeps its reduced model (2)/(17); this module is the plant a real vehicle would be:

    M ν̇_r = -C_RB(ν_r)ν_r - C_A(ν_r)ν_r + τ_hyd(ν_r) + τ_cf(ν_r) - g(q) + τ_act

with ν_r = [v_r, ω] (water-relative, body, at the body origin), ``M = M_RB + M_A`` (6x6, with
the off-diagonal rigid-body terms m S(r_G) and the added-mass couplings such as Y_ṙ, Z_q̇),
C(ν)ν in Kirchhoff's form for a symmetric 6x6 matrix (Fossen 2021, Ch. 3; for a diagonal M
it is the -S(ω)Mv_r, -S(v_r)Mv_r - S(ω)Jω of (2)), τ_hyd the source's derivative table (linear,
bilinear ν_j ν_k and ν_j|ν_j| terms), τ_cf a strip-theory cross-flow integral, g the weight at
r_G and the buoyancy at r_B. With a constant current, M_RB ν̇ + C_RB(ν)ν = M_RB ν̇_r +
C_RB(ν_r)ν_r, so the rigid-body terms may be written in ν_r as (17) does. The plant state is
the same 13 floats as the reduced plant's (vehicle.py); fin angles are a separate 4-float state.

Data: the ``[full]`` tables of the vehicle TOML files (derivation and sources in
docs/vehicles.md); a user vehicle gives the same tables as ``[vehicle.full]``.
"""

import re
from collections import namedtuple
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ..core.jit import njit, njit_inline
from ..core.layouts import APPLIED_NAMES, FIN_NAMES, LOG_COLUMNS, N_ACT, N_FINS  # noqa: F401
from ..core.rk4 import rk4_inplace
from .vehicle import N_PLANT, ParameterError, kinematics_into

PLANT_REDUCED = 0
PLANT_FULL = 1
PLANT_MODELS = {"reduced": PLANT_REDUCED, "full": PLANT_FULL}
ACT_IDEAL = 0
ACT_FINS = 1
ACTUATOR_MODELS = {"ideal": ACT_IDEAL, "fins": ACT_FINS}

DOF = "XYZKMN"  # force / moment letters
VEL = "uvwpqr"  # velocity letters
# Fin channels: rudder (yaw), stern planes (pitch), bow planes (pitch, ganged to the stern
# planes), differential stern planes (roll).
FIN_CHANNELS = ("r", "s", "b", "d")
N_LOG = len(LOG_COLUMNS)
N_SCRATCH = 19  # floats of scratch full_rates needs
# Cross-flow strips of the midpoint rule (MSS npsauv.m uses 11 points L/10 apart).
N_STRIPS = 20
U_FLOOR = 1e-3  # m/s: the allocation divides by max(u², U_FLOOR²)

# The arrays the compiled kernels take (float64 throughout; one numba type for every plant).
# The derivative table and the fin terms are kept as sparse term lists over the vector
# e = [ν (6), |ν| (6), 1]: term n adds c[n] e[a[n]] e[b[n]] (times ε when wake[n] = 1, and
# times the fin angle δ[ch[n]] (δ² when sq[n] = 1) when ch[n] >= 0) to force row i[n].
FullArrays = namedtuple("FullArrays", [
    "Minv", "MRB", "MA", "use_CA", "t_i", "t_a", "t_b", "t_c", "t_wake", "t_ch", "t_sq",
    "cf_x", "cf_y", "cf_z", "W", "B", "r_G", "r_B",
    "has_wake", "wake_eta", "wake_ct", "wake_r2cd0",
])
E_ABS = 6  # e[6 + j] = |ν_j|
E_ONE = 12  # e[12] = 1


def term_lists(lin, bil, qabs, fins):
    """The sparse term lists of FullArrays from the dense tables of a FullModel."""
    rows = []  # (i, a, b, c, wake, channel, squared)
    for i in range(6):
        for j in range(6):
            if lin[i, j]:
                rows.append((i, j, E_ONE, lin[i, j], 0, -1, 0))
            if qabs[i, j]:
                rows.append((i, j, E_ABS + j, qabs[i, j], 0, -1, 0))
            for k in range(j, 6):
                if bil[i, j, k]:
                    rows.append((i, j, k, bil[i, j, k], 0, -1, 0))
                if fins["wake"][i, j, k]:
                    rows.append((i, j, k, fins["wake"][i, j, k], 1, -1, 0))
    for ch in range(N_FINS):
        for i in range(6):
            for wake, sfx in ((0, ""), (1, "_n")):
                if fins["uu" + sfx][ch, i]:
                    rows.append((i, 0, 0, fins["uu" + sfx][ch, i], wake, ch, 0))
                if fins["uu2" + sfx][ch, i]:
                    rows.append((i, 0, 0, fins["uu2" + sfx][ch, i], wake, ch, 1))
                for j in range(1, 6):
                    if fins["uv" + sfx][ch, i, j]:
                        rows.append((i, 0, j, fins["uv" + sfx][ch, i, j], wake, ch, 0))
    cols = list(zip(*rows)) if rows else [()] * 7
    as_int = lambda c: np.array(c, dtype=np.int64)  # noqa: E731
    return dict(t_i=as_int(cols[0]), t_a=as_int(cols[1]), t_b=as_int(cols[2]),
                t_c=np.array(cols[3], dtype=float), t_wake=as_int(cols[4]),
                t_ch=as_int(cols[5]), t_sq=as_int(cols[6]))
ActuatorArrays = namedtuple("ActuatorArrays", [
    "model", "max_angle", "max_rate", "max_thrust", "gang", "k_prop", "b_yaw", "b_pitch",
    "b_roll",
])


# ---------------------------------------------------------------- reading the tables

def _scales(units, rho, L):
    """Dimensional factor of a coefficient, from the prime system (Fossen 2021, App. D.2):
    ½ρL^n with n = 2 (force) or 3 (moment), +1 for each angular rate in the term; added mass
    ½ρL³ (+1 for each rotational index). ``units = "SI"``: 1."""
    if units == "SI":
        return lambda base, n_rot: 1.0
    return lambda base, n_rot: 0.5 * rho * L ** (base + n_rot)


_TERM = re.compile(r"^([XYZKMN])_([uvwpqr])(?:([uvwpqr])|\|([uvwpqr])\|)?$")
_FIN = re.compile(r"^([XYZKMN])_(u[uvwpqr])_d([rsbd])(2)?$")
_ADDED = re.compile(r"^([XYZKMN])_([uvwpqr])dot$")


def _num(where, val, positive=False, allow_inf=False):
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not (
            np.isfinite(val) or (allow_inf and val == np.inf)):
        raise ParameterError(where, f"must be a {'positive' if positive else 'finite'} number, "
                                    f"got {val!r}")
    if positive and not val > 0:
        raise ParameterError(where, f"must be > 0, got {val!r}")
    return float(val)


def _table(data, key, where, required=True):
    val = data.get(key)
    if val is None:
        if required:
            raise ParameterError(f"{where}.{key}", "required table")
        return {}
    if not isinstance(val, dict):
        raise ParameterError(f"{where}.{key}", "must be a table")
    return val


def _derivatives(tab, where, scale, lin, bil, qabs, allow_linear):
    """Fill lin (6x6), bil (6x6x6, j <= k) and qabs (6x6) from keys such as ``Y_uv``
    (Y += c u v), ``N_r|r|`` (N += c r|r|) and ``X_u`` (X += c u)."""
    for key, val in tab.items():
        m = _TERM.match(key)
        f = f"{where}.{key}"
        if not m or (m.group(3) is None and m.group(4) is not None and m.group(4) != m.group(2)):
            raise ParameterError(f, "unknown term; write F_ab (c a b), F_a|a| (c a|a|) or F_a "
                                    "(c a) with F in X Y Z K M N and a, b in u v w p q r")
        c = _num(f, val)
        i = DOF.index(m.group(1))
        base = 2 if i < 3 else 3
        j = VEL.index(m.group(2))
        if m.group(3):
            k = VEL.index(m.group(3))
            j, k = min(j, k), max(j, k)
            bil[i, j, k] += c * scale(base, (j >= 3) + (k >= 3))
        elif m.group(4):
            qabs[i, j] += c * scale(base, 2 * (j >= 3))
        else:
            if not allow_linear:
                raise ParameterError(f, "linear terms need units = \"SI\" (a primed linear term "
                                        "needs a reference speed)")
            lin[i, j] += c


@dataclass(frozen=True, eq=False)
class FullModel:
    """A vehicle's complete 6-DOF model, dimensional (SI), about the body origin."""

    name: str
    M_RB: np.ndarray  # 6x6
    M_A: np.ndarray  # 6x6
    added_mass_coriolis: bool
    lin: np.ndarray  # 6x6
    bil: np.ndarray  # 6x6x6
    qabs: np.ndarray  # 6x6
    crossflow: tuple  # (x stations, ½ρ Cd_y H dx, ½ρ Cd_z B dx), or empty arrays
    weight_N: float
    buoyancy_N: float
    r_G: np.ndarray
    r_B: np.ndarray
    fins: dict  # arrays of the fin terms (see arrays())
    fin_max_angle: float  # rad
    fin_max_rate: float  # rad/s
    pitch_gang: float  # bow-plane angle per stern-plane angle
    max_thrust_N: float
    prop_torque_per_thrust: float  # m (K = k T)
    wake: tuple  # (has_wake, eta coefficient, ct, ½ρL² C_d0), Healey's ε

    @property
    def M(self):
        return self.M_RB + self.M_A

    def arrays(self):
        x, cy, cz = self.crossflow
        return FullArrays(
            Minv=np.linalg.inv(self.M), MRB=self.M_RB.copy(), MA=self.M_A.copy(),
            use_CA=1.0 if self.added_mass_coriolis else 0.0,
            **term_lists(self.lin, self.bil, self.qabs, self.fins),
            cf_x=x.copy(), cf_y=cy.copy(), cf_z=cz.copy(), W=float(self.weight_N),
            B=float(self.buoyancy_N), r_G=self.r_G.copy(), r_B=self.r_B.copy(),
            has_wake=float(self.wake[0]), wake_eta=float(self.wake[1]),
            wake_ct=float(self.wake[2]), wake_r2cd0=float(self.wake[3]))

    def actuator_arrays(self, model, max_angle=None, max_rate=None):
        """The allocation's data: pitch, yaw and roll moment per (u² rad) of the channels."""
        uu = self.fins["uu"]
        return ActuatorArrays(
            model=int(model), max_angle=float(self.fin_max_angle if max_angle is None
                                              else max_angle),
            max_rate=float(self.fin_max_rate if max_rate is None else max_rate),
            max_thrust=float(self.max_thrust_N), gang=float(self.pitch_gang),
            k_prop=float(self.prop_torque_per_thrust), b_yaw=float(uu[0, 5]),
            b_pitch=float(uu[1, 4] + self.pitch_gang * uu[2, 4]), b_roll=float(uu[3, 3]))


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _vec(where, data, key, n, default=None):
    val = data.get(key, default)
    try:
        arr = np.array(val, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ParameterError(f"{where}.{key}", f"must be a list of {n} finite numbers, "
                                               f"got {val!r}")
    return arr


_FULL_KEYS = {"citation", "units", "rho_kgm3", "length_m", "weight_N", "buoyancy_N",
              "gravity_mps2", "inertia_kgm2", "products_of_inertia_kgm2",
              "center_of_gravity_m", "center_of_buoyancy_m", "added_mass_coriolis",
              "added_mass", "derivatives", "crossflow", "fins", "propeller", "propeller_wake"}


def full_model_from_table(data, where="vehicle.full", name="custom"):
    """A FullModel from a ``[full]`` table (see the vehicle TOML files for the layout)."""
    if not isinstance(data, dict):
        raise ParameterError(where, "must be a table")
    unknown = sorted(set(data) - _FULL_KEYS)
    if unknown:
        raise ParameterError(f"{where}.{unknown[0]}", "unknown key; allowed: "
                             + ", ".join(sorted(_FULL_KEYS)))
    units = data.get("units", "SI")
    if units not in ("SI", "prime"):
        raise ParameterError(f"{where}.units", f"must be \"SI\" or \"prime\", got {units!r}")
    rho = _num(f"{where}.rho_kgm3", data.get("rho_kgm3", 1025.0))
    L = _num(f"{where}.length_m", data.get("length_m", float("nan")) if units == "prime"
             else data.get("length_m", 1.0))
    if rho <= 0 or L <= 0:
        raise ParameterError(f"{where}.length_m", "rho_kgm3 and length_m must be > 0")
    g = _num(f"{where}.gravity_mps2", data.get("gravity_mps2", 9.81))
    W = _num(f"{where}.weight_N", data.get("weight_N"))
    B = _num(f"{where}.buoyancy_N", data.get("buoyancy_N", W))
    if W <= 0 or B < 0 or g <= 0:
        raise ParameterError(f"{where}.weight_N", "weight_N and gravity_mps2 must be > 0, "
                                                  "buoyancy_N >= 0")
    m = W / g
    Ix, Iy, Iz = _vec(where, data, "inertia_kgm2", 3)
    Ixy, Iyz, Ixz = _vec(where, data, "products_of_inertia_kgm2", 3, [0.0, 0.0, 0.0])
    r_G = _vec(where, data, "center_of_gravity_m", 3, [0.0, 0.0, 0.0])
    r_B = _vec(where, data, "center_of_buoyancy_m", 3, [0.0, 0.0, 0.0])
    I_O = np.array([[Ix, -Ixy, -Ixz], [-Ixy, Iy, -Iyz], [-Ixz, -Iyz, Iz]])
    M_RB = np.zeros((6, 6))
    M_RB[0:3, 0:3] = m * np.eye(3)
    M_RB[0:3, 3:6] = -m * _skew(r_G)
    M_RB[3:6, 0:3] = m * _skew(r_G)
    M_RB[3:6, 3:6] = I_O
    scale = _scales(units, rho, L)

    M_A = np.zeros((6, 6))
    for key, val in _table(data, "added_mass", where).items():
        mm = _ADDED.match(key)
        f = f"{where}.added_mass.{key}"
        if not mm:
            raise ParameterError(f, "unknown term; write F_adot (F in X Y Z K M N, a in u v w "
                                    "p q r), e.g. Y_rdot")
        i, j = DOF.index(mm.group(1)), VEL.index(mm.group(2))
        M_A[i, j] = -_num(f, val) * scale(3, (i >= 3) + (j >= 3))
    if not np.allclose(M_A, M_A.T, rtol=1e-9, atol=1e-12):
        i, j = np.argwhere(~np.isclose(M_A, M_A.T, rtol=1e-9, atol=1e-12))[0]
        raise ParameterError(f"{where}.added_mass.{DOF[i]}_{VEL[j]}dot",
                             f"must equal {DOF[j]}_{VEL[i]}dot (M_A symmetric)")
    M = M_RB + M_A
    eig = np.linalg.eigvalsh(0.5 * (M + M.T))
    if eig[0] <= 0:
        raise ParameterError(f"{where}.added_mass", "M_RB + M_A must be positive definite "
                                                    f"(smallest eigenvalue {eig[0]:.6g})")

    lin, bil, qabs = np.zeros((6, 6)), np.zeros((6, 6, 6)), np.zeros((6, 6))
    _derivatives(_table(data, "derivatives", where), f"{where}.derivatives", scale, lin, bil,
                 qabs, allow_linear=units == "SI")

    cf = _table(data, "crossflow", where, required=False)
    x = cy = cz = np.zeros(0)
    if cf:
        cw = f"{where}.crossflow"
        bad = sorted(set(cf) - {"Cd_y", "Cd_z", "height_m", "width_m"})
        if bad:
            raise ParameterError(f"{cw}.{bad[0]}", "unknown key; allowed: Cd_y, Cd_z, "
                                                   "height_m, width_m")
        vals = {k: _num(f"{cw}.{k}", cf.get(k)) for k in ("Cd_y", "Cd_z", "height_m", "width_m")}
        dx = L / N_STRIPS
        x = -L / 2 + dx * (np.arange(N_STRIPS) + 0.5)
        cy = np.full(N_STRIPS, 0.5 * rho * vals["Cd_y"] * vals["height_m"] * dx)
        cz = np.full(N_STRIPS, 0.5 * rho * vals["Cd_z"] * vals["width_m"] * dx)

    fins = {"uu": np.zeros((N_FINS, 6)), "uu2": np.zeros((N_FINS, 6)),
            "uv": np.zeros((N_FINS, 6, 6)), "uu_n": np.zeros((N_FINS, 6)),
            "uu2_n": np.zeros((N_FINS, 6)), "uv_n": np.zeros((N_FINS, 6, 6)),
            "wake": np.zeros((6, 6, 6))}
    ft = _table(data, "fins", where, required=False)
    fw = f"{where}.fins"
    fin_keys = {"max_angle_deg", "max_rate_degps", "pitch_gang", "coefficients",
                "wake_coefficients"}
    bad = sorted(set(ft) - fin_keys)
    if bad:
        raise ParameterError(f"{fw}.{bad[0]}", "unknown key; allowed: " + ", ".join(
            sorted(fin_keys)))
    for tab_key, suffix in (("coefficients", ""), ("wake_coefficients", "_n")):
        for key, val in _table(ft, tab_key, fw, required=False).items():
            mm = _FIN.match(key)
            f = f"{fw}.{tab_key}.{key}"
            if not mm:
                raise ParameterError(f, "unknown term; write F_uu_dC (c u² δ), F_uu_dC2 "
                                        "(c u² δ²) or F_ua_dC (c u a δ) with C in r s b d")
            i = DOF.index(mm.group(1))
            c = FIN_CHANNELS.index(mm.group(3))
            j = VEL.index(mm.group(2)[1])
            val = _num(f, val) * scale(2 if i < 3 else 3, j >= 3)
            if j == 0:
                fins[("uu2" if mm.group(4) else "uu") + suffix][c, i] += val
            elif mm.group(4):
                raise ParameterError(f, "squared deflections only as F_uu_dC2")
            else:
                fins["uv" + suffix][c, i, j] += val
    max_angle = np.deg2rad(_num(f"{fw}.max_angle_deg", ft.get("max_angle_deg", 20.0), True))
    max_rate = np.deg2rad(_num(f"{fw}.max_rate_degps", ft.get("max_rate_degps", 30.0), True))
    gang = _num(f"{fw}.pitch_gang", ft.get("pitch_gang", 0.0))

    pt = _table(data, "propeller", where, required=False)
    pw = f"{where}.propeller"
    bad = sorted(set(pt) - {"max_thrust_N", "torque_per_thrust_m", "model", "eta_per_radps",
                            "thrust_coefficient", "drag_coefficient", "max_rpm"})
    if bad:
        raise ParameterError(f"{pw}.{bad[0]}", "unknown key")
    wake = (0.0, 0.0, 0.0, 0.0)
    if pt.get("model", "thrust") == "healey":
        # Healey & Lienard: thrust ½ρL² C_d0 (η_c n)|η_c n|, η = η_c n / u; C_t = c_t L² |η|η / 2
        eta_c = _num(f"{pw}.eta_per_radps", pt.get("eta_per_radps"), True)
        ct = _num(f"{pw}.thrust_coefficient", pt.get("thrust_coefficient"), True) * L * L / 2
        r2cd0 = 0.5 * rho * L * L * _num(f"{pw}.drag_coefficient", pt.get("drag_coefficient"),
                                         True)
        n_max = _num(f"{pw}.max_rpm", pt.get("max_rpm"), True) * 2 * np.pi / 60
        max_thrust = r2cd0 * (eta_c * n_max) ** 2
        wake = (1.0, eta_c, ct, r2cd0)
        wt = _table(data, "propeller_wake", where, required=False)
        scratch_l, scratch_q = np.zeros((6, 6)), np.zeros((6, 6))
        _derivatives(wt, f"{where}.propeller_wake", scale, scratch_l, fins["wake"], scratch_q,
                     allow_linear=False)
        if np.any(scratch_q):
            raise ParameterError(f"{where}.propeller_wake", "only F_ab terms (times ε)")
    elif pt.get("model", "thrust") == "thrust":
        max_thrust = _num(f"{pw}.max_thrust_N", pt.get("max_thrust_N", float("inf")),
                          positive=True, allow_inf=True)
    else:
        raise ParameterError(f"{pw}.model", f"must be \"thrust\" or \"healey\", "
                                            f"got {pt.get('model')!r}")
    k_prop = _num(f"{pw}.torque_per_thrust_m", pt.get("torque_per_thrust_m", 0.0))
    return FullModel(
        name=name, M_RB=M_RB, M_A=M_A,
        added_mass_coriolis=bool(data.get("added_mass_coriolis", False)), lin=lin, bil=bil,
        qabs=qabs, crossflow=(x, cy, cz), weight_N=W, buoyancy_N=B, r_G=r_G, r_B=r_B,
        fins=fins, fin_max_angle=float(max_angle), fin_max_rate=float(max_rate),
        pitch_gang=gang, max_thrust_N=float(max_thrust), prop_torque_per_thrust=k_prop,
        wake=wake)


def preset_full_model(preset):
    """The FullModel of a shipped vehicle preset (its ``[full]`` tables)."""
    import tomllib
    path = resources.files("usbl_homing") / "vehicles" / f"{preset}.toml"
    data = tomllib.loads(path.read_text())
    if "full" not in data:
        raise ParameterError("plant.model", f"vehicle preset {preset!r} has no [full] tables")
    return full_model_from_table(data["full"], where=f"vehicles/{preset}.toml: full",
                                 name=preset)


def empty_arrays():
    """Placeholder FullArrays / ActuatorArrays for a reduced plant (one numba type)."""
    z66 = np.zeros((6, 6))
    empty_fins = {k: np.zeros((N_FINS, 6)) for k in ("uu", "uu2", "uu_n", "uu2_n")}
    empty_fins.update(uv=np.zeros((N_FINS, 6, 6)), uv_n=np.zeros((N_FINS, 6, 6)),
                      wake=np.zeros((6, 6, 6)))
    fa = FullArrays(
        Minv=np.eye(6), MRB=np.eye(6), MA=z66.copy(), use_CA=0.0,
        **term_lists(z66, np.zeros((6, 6, 6)), z66, empty_fins),
        cf_x=np.zeros(0), cf_y=np.zeros(0), cf_z=np.zeros(0), W=0.0, B=0.0,
        r_G=np.zeros(3), r_B=np.zeros(3), has_wake=0.0, wake_eta=0.0, wake_ct=0.0,
        wake_r2cd0=0.0)
    act = ActuatorArrays(model=ACT_IDEAL, max_angle=0.0, max_rate=0.0, max_thrust=0.0,
                         gang=0.0, k_prop=0.0, b_yaw=0.0, b_pitch=0.0, b_roll=0.0)
    return fa, act


# ---------------------------------------------------------------- scenario keys

@dataclass(frozen=True)
class PlantSpec:
    """What ``[plant]`` and ``[actuators]`` chose: the plant model and the actuator model."""

    model: str = "reduced"
    actuators: str = "ideal"
    full: FullModel = None
    fin_max_angle: float = None  # rad, an override of the vehicle's value
    fin_max_rate: float = None  # rad/s


def loop_arrays(spec):
    """(plant_model, FullArrays, ActuatorArrays) for simulation.LoopConfig."""
    if spec is None or spec.model == "reduced":
        fa, act = empty_arrays()
        return PLANT_REDUCED, fa, act
    act = spec.full.actuator_arrays(ACTUATOR_MODELS[spec.actuators], spec.fin_max_angle,
                                    spec.fin_max_rate)
    return PLANT_FULL, spec.full.arrays(), act


# ---------------------------------------------------------------- the compiled model

@njit_inline
def _propeller_eps(u, tau6, eps_on, fa):
    """Healey's propeller-wake factor ε (MSS npsauv.m) from the thrust T = tau6[0]: with
    T = ½ρL²C_d0 (η_c n)|η_c n|, η = η_c n / u, C_t = c_t |η|η; 0 without the wake model."""
    if not (eps_on and fa.has_wake > 0.0):
        return 0.0
    T = tau6[0]
    en = np.sqrt(abs(T) / fa.wake_r2cd0)
    uu = u if abs(u) > U_FLOOR else (U_FLOOR if u >= 0.0 else -U_FLOOR)
    eta = (en if T >= 0.0 else -en) / uu
    ct = fa.wake_ct * abs(eta) * eta
    if ct + 1.0 < 0.0:
        return -1.0
    sgn = (1.0 if T >= 0.0 else -1.0) * (1.0 if uu >= 0.0 else -1.0)
    return -1.0 + sgn * (np.sqrt(ct + 1.0) - 1.0) / (np.sqrt(fa.wake_ct + 1.0) - 1.0)


@njit_inline
def _add_terms(e, fins, eps, fa, f, fins_only):
    """f[i] += c e[a] e[b] (× ε) (× δ or δ²) over the term lists (all, or the fin terms)."""
    for n in range(fa.t_c.shape[0]):
        ch = fa.t_ch[n]
        if fins_only and ch < 0:
            continue
        val = fa.t_c[n] * e[fa.t_a[n]] * e[fa.t_b[n]]
        if fa.t_wake[n] != 0:
            val *= eps
        if ch >= 0:
            d = fins[ch]
            val *= d * d if fa.t_sq[n] != 0 else d
        f[fa.t_i[n]] += val


@njit_inline
def _fill_e(x, e):
    for j in range(6):
        e[j] = x[7 + j]
        e[6 + j] = abs(x[7 + j])
    e[12] = 1.0


@njit
def applied_for_log(x, tau6, fins, eps_on, fa, out):
    """The actuators' generalized force at state x (the log's tau_applied_*): tau6 plus the
    fin terms (u² δ, u² δ², u ν_j δ, and for NPS their wake parts × ε)."""
    e = np.empty(13)
    _fill_e(x, e)
    eps = _propeller_eps(x[7], tau6, eps_on, fa)
    for i in range(6):
        out[i] = tau6[i]
    _add_terms(e, fins, eps, fa, out, True)


@njit_inline
def _coriolis_sub(Mx, nu, f):
    """f -= C(ν)ν for a symmetric 6x6 Mx in Kirchhoff's form: h = Mx ν,
    C(ν)ν = [ω × h1; v × h1 + ω × h2] (Kirchhoff; Fossen 2021, Ch. 3)."""
    h0 = h1 = h2 = h3 = h4 = h5 = 0.0
    for j in range(6):
        h0 += Mx[0, j] * nu[j]
        h1 += Mx[1, j] * nu[j]
        h2 += Mx[2, j] * nu[j]
        h3 += Mx[3, j] * nu[j]
        h4 += Mx[4, j] * nu[j]
        h5 += Mx[5, j] * nu[j]
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    f[0] -= q * h2 - r * h1
    f[1] -= r * h0 - p * h2
    f[2] -= p * h1 - q * h0
    f[3] -= (v * h2 - w * h1) + (q * h5 - r * h4)
    f[4] -= (w * h0 - u * h2) + (r * h3 - p * h5)
    f[5] -= (u * h1 - v * h0) + (p * h4 - q * h3)


@njit_inline
def full_rates(x, tau6, fins, eps_on, fa, current_ned, out, s):
    """ẋ of the full plant into ``out`` (13); ``s`` is scratch (N_SCRATCH floats). Kinematics
    as in vehicle.plant_rates (ṗ = R v_r + v_c, q̇ = ½ q ⊗ [0, ω])."""
    u, v, w = x[7], x[8], x[9]
    q, r = x[11], x[12]
    R20, R21, R22 = kinematics_into(x, current_ned, out)
    e = s[0:13]  # [ν, |ν|, 1]
    f = s[13:19]
    _fill_e(x, e)
    for i in range(6):
        f[i] = tau6[i]
    # the derivative table, the fin terms and the propeller-wake terms (× ε)
    _add_terms(e, fins, _propeller_eps(u, tau6, eps_on, fa), fa, f, False)
    # -C_RB(ν_r)ν_r, and -C_A(ν_r)ν_r unless the derivatives already hold it
    _coriolis_sub(fa.MRB, e, f)
    if fa.use_CA > 0.0:
        _coriolis_sub(fa.MA, e, f)
    # cross-flow drag, strip theory: local (v + x r, w - x q), each c v_l|v_l|
    for k in range(fa.cf_x.shape[0]):
        xs = fa.cf_x[k]
        vl = v + xs * r
        wl = w - xs * q
        dy = -fa.cf_y[k] * vl * abs(vl)
        dz = -fa.cf_z[k] * wl * abs(wl)
        f[1] += dy
        f[2] += dz
        f[4] -= xs * dz
        f[5] += xs * dy
    # weight W at r_G, buoyancy B at r_B (NED z down): body-frame e3 = [R20, R21, R22]
    W, B, rG, rB = fa.W, fa.B, fa.r_G, fa.r_B
    f[0] += (W - B) * R20
    f[1] += (W - B) * R21
    f[2] += (W - B) * R22
    f[3] += W * (rG[1] * R22 - rG[2] * R21) - B * (rB[1] * R22 - rB[2] * R21)
    f[4] += W * (rG[2] * R20 - rG[0] * R22) - B * (rB[2] * R20 - rB[0] * R22)
    f[5] += W * (rG[0] * R21 - rG[1] * R20) - B * (rB[0] * R21 - rB[1] * R20)
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += fa.Minv[i, j] * f[j]
        out[7 + i] = acc


@njit
def full_derivative(x, tau6, fins, eps_on, fa, current_ned):
    """ẋ of the full plant as a new array (tests and linearisation)."""
    out = np.empty(N_PLANT)
    full_rates(x, tau6, fins, eps_on, fa, current_ned, out, np.empty(N_SCRATCH))
    return out


@njit
def _full_rate(t, x, out, args):
    """ẋ of the full plant for ``rk4.rk4_inplace``: args = (τ6, fins, eps_on, fa, v_c, s)."""
    tau6, fins, eps_on, fa, current_ned, s = args
    full_rates(x, tau6, fins, eps_on, fa, current_ned, out, s)


@njit
def rk4_full_inplace(x, tau6, fins, eps_on, dt, fa, current_ned, work, s):
    """One RK4 step of the full plant in place, inputs and fin angles held (as
    simulation.rk4_plant_inplace); ``work`` (5, 13) and ``s`` (N_SCRATCH) are scratch."""
    rk4_inplace(_full_rate, 0.0, x, N_PLANT, dt, False, work[2], work[1], work[0], work[4],
                (tau6, fins, eps_on, fa, current_ned, s))


@njit
def full_step(x, tau6, fins, eps_on, dt, fa, current_ned):
    """``rk4_full_inplace`` on a copy: the new state."""
    xn = x.copy()
    rk4_full_inplace(xn, tau6, fins, eps_on, dt, fa, current_ned, np.empty((5, N_PLANT)),
                     np.empty(N_SCRATCH))
    return xn


# ---------------------------------------------------------------- fins and propeller

@njit
def allocate(tau, u, act, tau6, fin_cmd):
    """The law's (saturated) τ = [τ_u, τ_p, τ_q, τ_r] to actuator commands. Ideal: tau6 =
    [τ_u, 0, 0, τ_p, τ_q, τ_r]. Fins: propeller thrust τ_u (within ±max_thrust, its roll
    torque k T) and fin angles δ = τ / (b u²) for rudder (yaw), stern planes with the bow planes
    ganged (pitch) and differential stern planes (roll), each within ±max_angle, the roll
    deflection within what the stern planes leave (|δ_s| + |δ_d| <= max_angle)."""
    for i in range(6):
        tau6[i] = 0.0
    if act.model == ACT_IDEAL:
        tau6[0] = tau[0]
        tau6[3] = tau[1]
        tau6[4] = tau[2]
        tau6[5] = tau[3]
        for c in range(N_FINS):
            fin_cmd[c] = 0.0
        return
    T = min(max(tau[0], -act.max_thrust), act.max_thrust)
    tau6[0] = T
    tau6[3] = act.k_prop * T
    u2 = max(u * u, U_FLOOR * U_FLOOR)
    lim = act.max_angle
    dr = _clip(tau[3] / (act.b_yaw * u2), lim) if act.b_yaw != 0.0 else 0.0
    ds = _clip(tau[2] / (act.b_pitch * u2), lim) if act.b_pitch != 0.0 else 0.0
    dd = _clip(tau[1] / (act.b_roll * u2), lim - abs(ds)) if act.b_roll != 0.0 else 0.0
    fin_cmd[0] = dr
    fin_cmd[1] = ds
    fin_cmd[2] = act.gang * ds
    fin_cmd[3] = dd


@njit
def _clip(a, lim):
    return lim if a > lim else (-lim if a < -lim else a)


@njit
def move_fins(fins, fin_cmd, dt, act):
    """Fins move toward their commands at most max_rate dt per plant step."""
    step = act.max_rate * dt
    for c in range(N_FINS):
        d = fin_cmd[c] - fins[c]
        fins[c] += _clip(d, step)


__all__ = ["FullModel", "FullArrays", "ActuatorArrays", "PlantSpec", "full_model_from_table",
           "preset_full_model", "loop_arrays", "full_derivative",
           "full_step", "rk4_full_inplace", "allocate", "move_fins", "LOG_COLUMNS"]
