"""Load-time checks of a whole scenario, beyond each field's own range: what makes a run
meaningless (refused) or surprising (warned). Each message names the field, the value and
what would work.

- The integration step against the loop's linearised modes: RK4 at dt is stable for an
  eigenvalue λ iff |R(λ dt)| <= 1 with R(z) = 1 + z + z²/2 + z³/6 + z⁴/24 (on the negative
  real axis up to |λ dt| = 2.785, at 123° only up to 2.616); the sampled law (command held
  over T) and the sampled observer iff the spectral radius of their discrete closed loops,
  linearised at z = 0, is below 1 (``sampled_law_matrix``, ``sampled_observer_matrix``).
- A start inside the stop radius, or a stop radius (or R_min) not smaller than the start
  range: nothing would be tested.
- An array within a hair of coplanar; weight different from buoyancy (warnings).
- d20 (``initial.free_direction_body``) too near the first column of R_e (``free_direction``).
"""

import warnings

import numpy as np

from .core.errors import ScenarioError
from .core.layouts import COLUMNS

RK4_LIMIT = 2.785  # |λ dt| at the edge of RK4's stability region on the negative real axis
ACCURACY = 0.5  # |λ dt| above which RK4 errs by more than ~4e-4 per step (warned)
TOL = 1e-12  # |R| or a spectral radius up to 1 + TOL counts as stable (rounding)
# d20 closer than this to ±r1 (the first column of R_e) is refused. R_e's second column is
# d20's part orthogonal to r1, normalised once at t0 (``free_direction``): at the limit its
# rounding is about 1e-16 / 1e-6 = 1e-10 rad, and a change δ of d20 turns it by δ / angle.
FREE_DIRECTION_MIN_ANGLE = 1e-6  # rad


class StepWarning(UserWarning):
    """An integration step that is stable but costs accuracy."""


class GeometryWarning(UserWarning):
    """A receiver array or vehicle that runs but degrades what the law sees or does."""


# ---------------------------------------------------------------- stability of the steps

def rk4_factor(z):
    """RK4's stability polynomial R(z) = 1 + z + z²/2 + z³/6 + z⁴/24: one step of ẋ = λx
    multiplies x by R(λ dt)."""
    z = np.asarray(z, dtype=complex)
    return 1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0)))


def rk4_matrix(A):
    """R(A) for a square matrix A: one RK4 step of ẋ = (A/dt) x."""
    A = np.asarray(A, dtype=float)
    out = np.eye(A.shape[0])
    for k in (4, 3, 2, 1):  # Horner: I + A(I + A/2(I + A/3(I + A/4)))
        out = np.eye(A.shape[0]) + (A @ out) / k
    return out


def expm(A):
    """e^A by scaling and squaring with a Taylor series of degree 18 on ‖A/2^s‖₁ <= 1/2
    (truncation below 1e-22 relative; tested against scipy.linalg.expm)."""
    A = np.asarray(A, dtype=float)
    norm = np.max(np.sum(np.abs(A), axis=0)) if A.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = A / 2.0 ** s
    n = A.shape[0]
    term, out = np.eye(n), np.eye(n)
    for k in range(1, 19):
        term = term @ X / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def spectral_radius(A):
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def _largest_stable(radius, h, grow=1.02):
    """The end of the first interval of stability: the h* with ``radius(h') <= 1 + TOL`` for
    every h' in (0, h*], scanned upward from h / 1e4 by ``grow`` and bisected (1e-6 relative);
    ``h`` if the whole of (0, h] is stable. (Not the largest stable h: the sampled observer's
    region, e.g., is not an interval.)"""
    lo = h * 1e-4
    if radius(lo) > 1.0 + TOL:
        return 0.0
    while lo < h:
        hi = min(lo * grow, h)
        if radius(hi) > 1.0 + TOL:
            while hi - lo > 1e-6 * lo:
                mid = 0.5 * (lo + hi)
                if radius(mid) <= 1.0 + TOL:
                    lo = mid
                else:
                    hi = mid
            return lo
        lo = hi
    return h


def rk4_limit(eigenvalues, h=None):
    """The largest step h with |R(λ h)| <= 1 for every λ given (Re λ <= 0), searched below
    ``h`` (default: past the whole region); inf if every λ is 0."""
    lam = np.asarray(eigenvalues, dtype=complex).ravel()
    lam = lam[np.abs(lam) > 0.0]
    if lam.size == 0:
        return np.inf
    radius = lambda step: float(np.max(np.abs(rk4_factor(lam * step))))  # noqa: E731
    return _largest_stable(radius, 3.0 / np.max(np.abs(lam)) if h is None else h)


def floor3(x):
    """x rounded down to 3 significant digits: a suggested limit that is itself accepted."""
    if not np.isfinite(x) or x <= 0.0:
        return x
    e = 10.0 ** (np.floor(np.log10(x)) - 2)
    return float(np.floor(x / e * (1 + 1e-12)) * e)


def error_system_matrix(gains):
    """The linearised Appendix E system at z = 0 in (z3, z4): ż3 = -½(K2 z3 + z4),
    ż4 = z3 - K3 z4 (z1 decouples, ż1 = -k1 z1; z2 is second order)."""
    I = np.eye(3)
    return np.block([[-0.5 * np.asarray(gains.K2, float), -0.5 * I],
                     [I, -np.asarray(gains.K3, float)]])


def error_system_rates(gains):
    """|λ| of the linearised Appendix E system at z = 0: (k1, |λ|max of the z3-z4 block)."""
    return float(gains.k1), float(np.max(np.abs(np.linalg.eigvals(error_system_matrix(gains)))))


def observer_matrix(k_obs):
    """Theorem 2's error system, one axis: d/dt [R ẽ, R ṽ_c] = [[-k_obs, -1], [1, 0]] [...]."""
    return np.array([[-k_obs, -1.0], [1.0, 0.0]])


def _cruise_damping(vehicle, speed):
    """(M⁻¹ D_v, J⁻¹ D_ω): the damping over the inertia, linearised at straight flight at
    ``speed`` (surge at speed, the rest at rest): D(x) x gives lin + 2 quad |x| on each axis."""
    lin, quad = vehicle.linear_damping, vehicle.quadratic_damping
    Dv = np.diag(lin[0:3] + 2.0 * quad[0:3] * np.array([speed, 0.0, 0.0]))
    return np.linalg.solve(vehicle.M, Dv), np.linalg.solve(vehicle.J, np.diag(lin[3:6]))


def sampled_law_matrix(gains, vehicle, T):
    """The sampled law's discrete closed loop in (z3, ω), linearised at z = 0 far from the
    target (ω_l -> 0, ω_g = -ω), with the torque held over T (zero-order hold):
    ż3 = -½ω, ω̇ = -J⁻¹D_ω ω + a_k, with a_k = J⁻¹D_ω ω_k + K2 ż3_k + z3_k - K3 z4_k
    the angular acceleration (22) commands at t_k (z4 = ω - K2 z3), propagated exactly by the
    exponential of the augmented matrix [[A, B], [0, 0]] T. The roll row is then replaced:
    d2 is turned by the held ω_g (exp(S(ω_g) T) d2), so z3's component about r1 = i_x
    advances by -½ T ω_x(t_k), not by the integral of ω_x."""
    I, Z = np.eye(3), np.zeros((3, 3))
    K2, K3 = np.asarray(gains.K2, float), np.asarray(gains.K3, float)
    _, Dw = _cruise_damping(vehicle, gains.desired_speed)
    aug = np.zeros((9, 9))
    aug[0:3, 3:6] = -0.5 * I
    aug[3:6, 3:6] = -Dw
    aug[3:6, 6:9] = I
    E = expm(aug * T)
    F = np.hstack([I + K3 @ K2, Dw - 0.5 * K2 - K3])
    P = E[0:6, 0:6] + E[0:6, 6:9] @ F
    P[0, :] = 0.0
    P[0, 0], P[0, 3] = 1.0, -0.5 * T
    return P


def sampled_surge_factor(gains, vehicle, T):
    """z1(t_{k+1}) / z1(t_k) for the held surge force: u̇ = -a z1 + (a - k1) z1(t_k), a the
    surge damping over m_u at V_d: 1 - k1 (1 - e^{-aT}) / a (1 - k1 T without drag)."""
    a = float(_cruise_damping(vehicle, gains.desired_speed)[0][0, 0])
    g = T if a * T < 1e-8 else -np.expm1(-a * T) / a
    return 1.0 - gains.k1 * g


def sampled_observer_matrix(k_obs, T, fixes_every=1):
    """The sampled observer's discrete error map, one axis, with a fix every ``fixes_every``
    control periods: at a fix, one RK4 step of (25) over T with v_r, ω held and e predicted
    by ė = -v_r - v̂_c (observer.observer_step_t), linearised at ω = 0. In the errors
    E = e - ê, W = v_c - v̂_c the step integrates Ė = -k E - W - k τ W(t_k), Ẇ = E + τ W(t_k)
    (the prediction's error τ W(t_k)); RK4 on the augmented state (E, W, τ W(t_k), W(t_k))
    is exact in τ. Between fixes, dead reckoning: E -= T W."""
    A = np.array([[-k_obs, -1.0, -k_obs, 0.0], [1.0, 0.0, 1.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    Rm = rk4_matrix(A * T)
    step = np.column_stack([Rm[0:2, 0], Rm[0:2, 1] + Rm[0:2, 3]])
    predict = np.array([[1.0, -T], [0.0, 1.0]])
    return np.linalg.matrix_power(predict, fixes_every - 1) @ step


def continuous_modes(sc):
    """(field name, eigenvalues in 1/s, which step integrates them) of the loop's linearised
    modes: the law's (Appendix E), the observer's (Theorem 2), the plant's damping."""
    g = sc.gains
    modes = [("controller.k1", np.array([-float(g.k1)]), "law"),
             ("controller.K2 and K3 (Appendix E)",
              np.linalg.eigvals(error_system_matrix(g)), "law")]
    if sc.current_mode == "observer":
        modes.append(("observer.k_obs", np.linalg.eigvals(observer_matrix(float(sc.k_obs))),
                      "observer"))
    v = sc.vehicle
    speed = g.desired_speed + float(np.linalg.norm(sc.current_ned))
    Dv, Dw = _cruise_damping(v, speed)
    plant = np.concatenate([np.linalg.eigvals(-Dv), np.linalg.eigvals(-Dw)])
    lin, quad = v.linear_damping, v.quadratic_damping
    ratios = np.concatenate([(lin[0:3] + 2.0 * quad[0:3] * np.array([speed, 0, 0]))
                             / np.diag(v.M), lin[3:6] / np.diag(v.J)])
    names = ("X_u/m_u", "Y_v/m_v", "Z_w/m_w", "K_p/J_xx", "M_q/J_yy", "N_r/J_zz")
    modes.append((f"vehicle.linear_damping ({names[int(np.argmax(ratios))]})", plant, "plant"))
    return modes


def fastest_rates(sc):
    """(name of the field, largest |λ| in 1/s, which step it limits) of the loop's modes."""
    return [(name, float(np.max(np.abs(lam))), kind) for name, lam, kind in continuous_modes(sc)]


def _fmt_eig(lam):
    lam = complex(lam)
    if abs(lam.imag) <= 1e-12 * abs(lam):
        return f"{lam.real:.4g}"
    return f"{lam.real:.4g} ± {abs(lam.imag):.4g}j"


def check_steps(sc):
    """Refuse a step outside a stability region; warn where accuracy suffers."""

    for name, lam, kind in continuous_modes(sc):
        if kind != "law" or sc.mode == "continuous":
            # RK4 at dt integrates the plant (both modes) and the law and observer
            # (continuous mode)
            if kind == "observer" and sc.mode == "sampled":
                continue
            amp = np.abs(rk4_factor(lam * sc.dt))
            k = int(np.argmax(amp))
            rate = float(np.max(np.abs(lam)))
            if amp[k] > 1.0 + TOL:
                limit = rk4_limit(lam, sc.dt)
                edge = rk4_limit([lam[k]]) * abs(lam[k])
                angle = np.degrees(np.angle(-lam[k]))
                raise ScenarioError(
                    f"simulation.dt_s: {name} gives the eigenvalue λ = {_fmt_eig(lam[k])} 1/s; "
                    f"at dt = {sc.dt:g} s, |λ dt| = {abs(lam[k]) * sc.dt:.4g} and RK4 "
                    f"amplifies it by |R(λ dt)| = {amp[k]:.4g} > 1 (on the ray "
                    f"{abs(angle):.0f}° from the negative real axis): beyond RK4's stability "
                    f"limit {edge:.4g}; use dt_s <= {floor3(limit):.3g} s (or change "
                    f"{name.split(' (')[0]})")
            if rate * sc.dt > ACCURACY:
                warnings.warn(f"simulation.dt_s: {name} = {rate:.4g} 1/s times dt = {sc.dt:g} s "
                              f"is {rate * sc.dt:.3g}: stable, but RK4 errs noticeably (above "
                              f"{ACCURACY}); dt_s <= {ACCURACY / rate:.3g} s keeps it accurate",
                              StepWarning, stacklevel=4)
    if sc.mode == "sampled":
        check_sampled(sc)


def loop_radii(gains, vehicle, T, k_obs=None, fixes_every=1):
    """{field: spectral radius} of the sampled loops' discrete closed loops at period T: the
    held surge force (k1), the held torque (K2, K3), and with ``k_obs`` the observer stepped
    at a fix every ``fixes_every`` periods (the loader's check and the step API's)."""
    out = {"controller.k1": abs(sampled_surge_factor(gains, vehicle, T)),
           "controller.K2": spectral_radius(sampled_law_matrix(gains, vehicle, T))}
    if k_obs is not None:
        out["observer.k_obs"] = spectral_radius(sampled_observer_matrix(float(k_obs), T,
                                                                         fixes_every))
    return out


def sampled_radii(sc, T):
    """``loop_radii`` of a scenario's law, its observer (if on) with its ping period."""
    ping = sc.realism.ping_period
    every = 1 if ping is None else max(1, int(round(ping / sc.control_period)))
    return loop_radii(sc.gains, sc.law_vehicle, T,
                      sc.k_obs if sc.current_mode == "observer" else None, every)


def check_sampled(sc):

    T = sc.control_period
    for name, r in sampled_radii(sc, T).items():
        if r > 1.0 + TOL:
            limit = _largest_stable(lambda h: sampled_radii(sc, h)[name], T)
            works = np.floor(limit / sc.dt * (1 + 1e-9)) * sc.dt  # a whole multiple of dt_s
            works = (f"control_period_s = {works:.6g} s or less" if works > 0.0 else
                     f"a smaller dt_s and control_period_s <= {floor3(limit):.3g} s")
            what = {"controller.k1": "the held surge force",
                    "controller.K2": "the held torque (attitude loop)",
                    "observer.k_obs": "the observer stepped at each fix"}[name]
            raise ScenarioError(
                f"simulation.control_period_s: {name} = {_gain_text(sc, name)}: {what} "
                f"sampled every {T:g} s has a discrete closed loop of spectral radius {r:.4g} "
                f"> 1 (linearised at z = 0): unstable beyond {floor3(limit):.3g} s; use "
                f"{works}")


def _matrix_text(K):
    K = np.asarray(K, float)
    if np.all(K == np.diag(np.diag(K))):
        return "[" + ", ".join(f"{x:g}" for x in np.diag(K)) + "]"
    return str(np.round(K, 6).tolist())


def _gain_text(sc, name):
    if name == "controller.k1":
        return f"{sc.gains.k1:g}"
    if name == "observer.k_obs":
        return f"{float(sc.k_obs):g}"
    return f"{_matrix_text(sc.gains.K2)} and controller.K3 = {_matrix_text(sc.gains.K3)}"


# ---------------------------------------------------------------- d20

def free_direction_angle(d20, r1):
    """The angle (rad, 0 to π/2) between the line of d20 and r1 (unit)."""
    d20 = np.asarray(d20, float)
    c = abs(float(d20 @ r1)) / np.linalg.norm(d20)
    s = np.linalg.norm(np.cross(d20, r1)) / np.linalg.norm(d20)
    return float(np.arctan2(s, c))


def free_direction(d20, r1, field="initial.free_direction_body"):
    """R_e's second column at t0 from a user's d20 (after eqs. 7 and 20): d20's part
    orthogonal to r1 = v_r^O / V_d (R_e's first column; d(t0) without a current), normalised
    once, so that the propagated d2 stays orthogonal to r1 and R_e is exact near the limit.
    Returns (d2, None), or (None, message) for a d20 within FREE_DIRECTION_MIN_ANGLE of ±r1."""
    d20 = np.asarray(d20, float)
    r1 = np.asarray(r1, float)
    angle = free_direction_angle(d20, r1)
    if angle < FREE_DIRECTION_MIN_ANGLE:
        axis = np.eye(3)[int(np.argmin(np.abs(r1)))]
        works = np.cross(r1, axis)
        works /= np.linalg.norm(works)
        return None, (
            f"{field}: {np.round(d20, 6).tolist()} is {angle:.3g} rad from the line of "
            f"r1 = {np.round(r1, 6).tolist()} (R_e's first column at t0, v_r^O / V_d of (20): "
            f"d(t0) without a current); it must be at least {FREE_DIRECTION_MIN_ANGLE:g} rad "
            f"away; use e.g. {np.round(works, 6).tolist()} (orthogonal to it) or \"level\"")
    d2 = d20 - (d20 @ r1) * r1
    return d2 / np.linalg.norm(d2), None


def check_geometry(sc):
    """Degenerate starts and stop radii are refused; a near-coplanar array is warned."""
    start = float(np.linalg.norm(np.asarray(sc.target_ned) - np.asarray(sc.position0_ned)))
    drawn_start = any(k in sc.random for k in ("initial_position_ned_m", "target_position_ned_m",
                                               "start_range_m"))
    if not drawn_start:
        check_start(sc, start)
    s = sc.array.singular_values  # of H_R
    cond = s[0] / s[-1]
    if cond > 100.0:
        from .sensing.sensors import direction_covariance

        sigma = sc.realism.toa_sigma
        noise = np.sqrt(np.max(np.linalg.eigvalsh(direction_covariance(sc.array, sigma))))
        extra = (f"; at usbl.toa_sigma_s = {sigma:g} s the direction noise reaches "
                 f"{noise * 1e3:.3g} mrad" if sigma > 0 else "")
        warnings.warn(f"array.receivers_m: the array is nearly coplanar (condition number of "
                      f"H_R {cond:.3g}): eq. (4) amplifies timing errors by that much along "
                      f"its thin axis{extra}", GeometryWarning, stacklevel=4)


def check_start(sc, start, drawn=False):
    """A start that leaves nothing to do, or a stop radius (or R_min) that swallows it.
    ``drawn``: the start (or target) came from the [random] table."""

    if drawn and start <= max(sc.stop_radius, sc.r_min):
        raise ScenarioError(
            f"random: the drawn start is {start:.6g} m from the target, not outside the stop "
            f"radius {sc.stop_radius:.6g} m (R_min {sc.r_min:.6g} m); draw starts farther away")
    if start == 0.0:
        raise ScenarioError("initial.position_ned_m: must differ from target.position_ned_m")
    if sc.r_min >= start:
        raise ScenarioError(
            f"vehicle.linear_damping: R_min = {sc.r_min:.6g} m (condition (14)/(23): 2 m_u V_d / "
            f"min(Y_v, Z_w) with a current) is not smaller than the start range {start:.6g} m; "
            "the theorems hold nowhere on the way; check Y_v, Z_w and m_u")
    if sc.stop_radius >= start:
        raise ScenarioError(
            f"simulation.stop_radius_m: {sc.stop_radius:.6g} m is not smaller than the start "
            f"range {start:.6g} m (the vehicle would stop at t = 0); use a smaller radius or "
            "start farther away")


def steady_vertical_speed(vehicle):
    """The steady heave speed w (m/s, z down) at which drag balances W - B:
    Z_w w + Z_|w|w w|w| = W - B."""
    net = vehicle.weight_N - vehicle.buoyancy_N
    a, b = vehicle.quadratic_damping[2], vehicle.linear_damping[2]
    if net == 0.0:
        return 0.0
    f = abs(net)
    w = f / b if a == 0.0 else (-b + np.sqrt(b * b + 4.0 * a * f)) / (2.0 * a)
    return float(np.sign(net) * w)


def check_ballast(sc):
    v = sc.vehicle
    net = v.weight_N - v.buoyancy_N
    if net != 0.0:
        w = steady_vertical_speed(v)
        way = "sinks" if net > 0 else "climbs"
        warnings.warn(
            f"vehicle.buoyancy_N: weight {v.weight_N:g} N and buoyancy {v.buoyancy_N:g} N differ "
            f"by {abs(net):.4g} N: left alone the vehicle {way} at about {abs(w):.3g} m/s (heave "
            "drag balancing the net force); the law compensates g_v only with its nominal model. "
            "Set vehicle.ballast = \"neutral\" for W = B", GeometryWarning, stacklevel=4)


def check_scenario(sc):
    check_geometry(sc)
    check_steps(sc)
    check_ballast(sc)
    check_log_size(sc)


MAX_LOG_BYTES = 8e9
MAX_STEPS = 1e10


def check_log_size(sc):
    """The run's log and step count, estimated before anything is allocated."""

    steps = sc.t_max / sc.dt
    if steps > MAX_STEPS:
        raise ScenarioError(f"simulation.t_max_s: t_max / dt = {steps:.3g} plant steps (at most "
                            f"{MAX_STEPS:g}); use a shorter t_max_s or a larger dt_s")
    size = (steps / sc.log_every + 2) * len(COLUMNS) * 8
    if size > MAX_LOG_BYTES:
        raise ScenarioError(f"simulation.log_every: a run to t_max would log {size / 1e9:.3g} GB "
                            f"(at most {MAX_LOG_BYTES / 1e9:g} GB); raise log_every to "
                            f"{int(np.ceil(sc.log_every * size / MAX_LOG_BYTES))} or more, or "
                            "lower t_max_s")
