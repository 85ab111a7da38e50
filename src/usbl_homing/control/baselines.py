"""Baseline homing laws: what AUVs fly today, guidance plus autopilots (Fossen, Handbook of
Marine Craft Hydrodynamics and Motion Control, 2nd ed., Wiley 2021, guidance and autopilot
chapters), on the same USBL fix of eq. (24), the same prediction between fixes and the same
saturation as the paper's law, in sampled mode only.

Guidance (the desired heading ψ_d and pitch θ_d):
- ``pure-pursuit``: ψ_d and θ_d point at the latest fix (or its prediction), r = R e;
- ``ilos``: integral line of sight along the start-to-transponder line, horizontal and
  vertical (Børhaug, Pavlov and Pettersen, CDC 2008; Caharija et al., IEEE TCST 2016; in
  Fossen's form ψ_d = π_h - atan((y_e + κ y_int)/Δ), ẏ_int = Δ y_e / (Δ² + (y_e + κ y_int)²));
- ``alos``: adaptive line of sight, ψ_d = π_h - β̂ - atan(y_e/Δ), θ_d = π_v + α̂ + atan(z_e/Δ),
  with the crab-angle estimates β̂, α̂ adapted by γ Δ/√(Δ² + e²) e and projected on
  |·| <= max_crab (Fossen and Aguiar, Automatica 163:111556, 2024; 3-D as in MSS's ALOS3D).

The line is fixed at the first control instant: through the transponder, along the first
fix rotated to NED by the AHRS (R_m e). Its azimuth π_h and elevation π_v (positive climbing)
define the path frame; the cross-track errors are [x_e, y_e, z_e] = R_y(π_v)ᵀ R_z(π_h)ᵀ (p - p_t)
with p - p_t = -R_m e, so no absolute position is needed: only the fix and the attitude.

As practitioners fly them (Fossen's MSS: ILOSpsi, ALOS3D with LOSobserver): the guidance
commands pass a reference filter (``reference_filter``: critically damped, second order, its
bandwidth ``reference_bandwidth``, by default half the heading autopilot's); ILOS and ALOS
switch, latched, to pursuit of the fix inside ``acceptance_radius_m`` of the transponder or
when that little remains along the track (default two look-aheads: a path-following law is
not flown at a point); past the transponder on the line they hold its depth (MSS levels off
after its last waypoint); ALOS's crab-angle estimates are bounded by MSS's 20 deg.

Autopilots (the same for all three): surge PI with drag feed-forward through τ_u; heading
and pitch as state feedback on the coupled sway-yaw and heave-pitch pairs of (2), through τ_r
and τ_q, on [sway (heave) velocity, rate error, angle error, its integral], designed by
autopilot.py on the vehicle's own linearisation at V_d; roll PD through τ_p; integrators
frozen while their channel saturates (conditional integration).

Gain rule (``design_gains``): the heading and pitch autopilots by autopilot.design_pair (pole
placement: the pair's own modes, an unstable one reflected, and the angle at ω_n with the
second-order Bessel pattern; ω_n = d/J of the channel, at least 0.05 rad/s, at most
π/(10 T_c)); surge and roll by pole placement on their own channel, m ẍ + d ẋ + k x = τ,
linearised at V_d (Fossen 2021, "PID pole placement"): critically damped at ω_n = d/m capped
at π/(10 T_c), K_p = m ω_n² - k, K_d = 2 ω_n m - d (each at least 0); the surge PI places
m s² + (d + K_p) s + K_i at a double pole -ω_n. Guidance: Δ = 10 V_d / ω_ψ with ω_ψ the yaw
channel's d/J (the guidance ten times slower than the heading loop); ILOS κ = V_d / 4 and ALOS
γ = V_d / (4 Δ²), both making the linearised cross-track loop (ẏ_e = -V_d y_e/Δ + V_d x,
ẋ = -(κ/Δ²) y_e or -γ y_e) critically damped.
"""

from collections import namedtuple

import numpy as np

from ..core.jit import njit

LAW_BATISTA = 0
LAW_PURE_PURSUIT = 1
LAW_ILOS = 2
LAW_ALOS = 3
LAWS = {"batista2009": LAW_BATISTA, "pure-pursuit": LAW_PURE_PURSUIT, "ilos": LAW_ILOS,
        "alos": LAW_ALOS}

# The kernel's gains (SI, radians).
BaselineGains = namedtuple("BaselineGains", [
    "Vd", "surge_ff_lin", "surge_ff_quad", "surge_kp", "surge_ki",
    "heading_kv", "heading_kp", "heading_ki", "heading_kd",
    "pitch_kw", "pitch_kp", "pitch_ki", "pitch_kd",
    "roll_kp", "roll_kd", "lookahead", "kappa", "gamma", "max_pitch", "max_crab",
    "ref_gain", "acceptance_radius",
])

# The controller state carried by the kernel, one small array per run:
# [line set, line direction t (NED, 3), ∫ũ, ∫ψ̃, ∫θ̃, horizontal, vertical guidance state
# (ILOS: y_int, z_int in s; ALOS: β̂, α̂ in rad), the reference filter's heading and its
# rate, the same for pitch (rad, rad/s), terminal phase latched (0/1)].
S_SET, S_LINE, S_IU, S_IPSI, S_ITHETA, S_H, S_V = 0, 1, 4, 5, 6, 7, 8
S_PSI_F, S_PSI_RATE, S_THETA_F, S_THETA_RATE, S_TERMINAL = 9, 10, 11, 12, 13
N_BASELINE_STATE = 14

# [baseline] keys -> (BaselineGains field, default, low, low open, high, unit, doc); a default
# None is the gain rule's value. scenario.FIELDS declares them from this table.
_RULE = "default: the gain rule (docs/comparison.md)"
BASELINE_KEYS = {
    "surge_kp": ("surge_kp", None, 0.0, False, 1e9, "N s/m", f"surge PI, K_p; {_RULE}"),
    "surge_ki": ("surge_ki", None, 0.0, False, 1e9, "N/m", f"surge PI, K_i; {_RULE}"),
    "heading_kv": ("heading_kv", None, -1e9, False, 1e9, "N m s/m",
                   f"heading autopilot, sway feedback; {_RULE}"),
    "heading_kp": ("heading_kp", None, -1e9, False, 1e9, "N m/rad",
                   f"heading autopilot, angle; {_RULE}"),
    "heading_ki": ("heading_ki", None, -1e9, False, 1e9, "N m/(rad s)",
                   f"heading autopilot, integral; {_RULE}"),
    "heading_kd": ("heading_kd", None, -1e9, False, 1e9, "N m s/rad",
                   f"heading autopilot, yaw rate; {_RULE}"),
    "pitch_kw": ("pitch_kw", None, -1e9, False, 1e9, "N m s/m",
                 f"pitch autopilot, heave feedback; {_RULE}"),
    "pitch_kp": ("pitch_kp", None, -1e9, False, 1e9, "N m/rad", f"pitch autopilot, angle; {_RULE}"),
    "pitch_ki": ("pitch_ki", None, -1e9, False, 1e9, "N m/(rad s)",
                 f"pitch autopilot, integral; {_RULE}"),
    "pitch_kd": ("pitch_kd", None, -1e9, False, 1e9, "N m s/rad",
                 f"pitch autopilot, pitch rate; {_RULE}"),
    "roll_kp": ("roll_kp", None, 0.0, False, 1e9, "N m/rad", f"roll PD; {_RULE}"),
    "roll_kd": ("roll_kd", None, 0.0, False, 1e9, "N m s/rad", f"roll PD; {_RULE}"),
    "lookahead_m": ("lookahead", None, 0.0, True, 1e7, "m",
                    f"LOS look-ahead Δ (both planes); {_RULE}"),
    "ilos_kappa_mps": ("kappa", None, 0.0, False, 1e3, "m/s",
                       f"ILOS integral gain κ (0: plain LOS); {_RULE}"),
    "alos_gamma": ("gamma", None, 0.0, False, 1e3, "1/(m s)",
                   f"ALOS adaptation gain γ (both planes); {_RULE}"),
    "max_pitch_deg": ("max_pitch", 45.0, 0.0, True, 89.0, "deg", "limit of the pitch command"),
    "max_crab_deg": ("max_crab", 20.0, 0.0, True, 89.0, "deg",
                     "ALOS projection bound on the crab-angle estimates (MSS's 20 deg)"),
    "reference_bandwidth": ("ref_gain", None, 0.0, False, 1e3, "rad/s",
                            "ω of the critically damped reference filter on ψ_d and θ_d; "
                            "0: the raw commands; default half the heading autopilot's "
                            "bandwidth"),
    "acceptance_radius_m": ("acceptance_radius", None, 0.0, False, 1e7, "m",
                            "ILOS/ALOS switch to pursuit (latched) inside this range or "
                            "this far along the track from the transponder; 0: never; "
                            "default 2 look-aheads"),
}
# in the order of autopilot.design_pair's gains: [sway or heave, rate, angle, integral]
HEADING_KEYS = ("heading_kv", "heading_kd", "heading_kp", "heading_ki")
PITCH_KEYS = ("pitch_kw", "pitch_kd", "pitch_kp", "pitch_ki")


def _pid(m, d, k, omega, zeta=1.0):
    """Fossen's PID pole placement for m ẍ + d ẋ + k x = τ: (K_p, K_i, K_d), each >= 0."""
    kp = max(m * omega * omega - k, 0.0)
    kd = max(2.0 * zeta * omega * m - d, 0.0)
    return kp, omega * kp / 10.0, kd


def _omega(m, d, control_period):
    return min(d / m, np.pi / (10.0 * control_period))


def design_gains(vehicle, Vd, control_period, channels=("heading", "pitch")):
    """The gain rule of the module docstring, on ``vehicle`` (the law's nominal model):
    a dict of the [baseline] keys with their values (SI, radians), and under "_design" each
    coupled autopilot's design (autopilot.design_pair: targets, closed-loop eigenvalues).
    ``channels``: the coupled autopilots to design (a user who gives every gain of one skips
    its design). Raises autopilot.DesignError naming the channel."""
    from .autopilot import bandwidth, design_pair

    M, J = vehicle.M, vehicle.J
    lin, quad = vehicle.linear_damping, vehicle.quadratic_damping
    k_rest = -vehicle.buoyancy_N * vehicle.r_B[2]  # B z_BG: roll and pitch righting, N m/rad
    m_u, d_u = M[0, 0], lin[0] + 2.0 * quad[0] * Vd  # surge drag linearised at V_d
    w_u = _omega(m_u, d_u, control_period)
    out = {"surge_kp": max(2.0 * w_u * m_u - d_u, 0.0), "surge_ki": m_u * w_u * w_u}
    design = {}
    for plane, keys in (("heading", HEADING_KEYS), ("pitch", PITCH_KEYS)):
        if plane in channels:
            design[plane] = design_pair(vehicle, Vd, control_period, plane)
            out.update(zip(keys, design[plane]["gains"]))
    w_phi = _omega(J[0, 0], lin[3], control_period)
    kp, _, kd = _pid(J[0, 0], lin[3], k_rest, w_phi)
    out["roll_kp"], out["roll_kd"] = kp, kd
    w_psi = _omega(J[2, 2], lin[5], control_period)
    delta = 10.0 * Vd / w_psi
    out["lookahead_m"] = delta
    out["ilos_kappa_mps"] = Vd / 4.0
    out["alos_gamma"] = Vd / (4.0 * delta * delta)
    out["acceptance_radius_m"] = 2.0 * delta
    w_ref = design["heading"]["bandwidth"] if "heading" in design else bandwidth(
        lin[5], J[2, 2], control_period)
    out["reference_bandwidth"] = 0.5 * w_ref
    for key in ("max_pitch_deg", "max_crab_deg"):
        out[key] = BASELINE_KEYS[key][1]
    out["_design"] = design
    return out


def read_baseline(top, law, mode, vehicle, Vd, control_period, error):
    """Read the [baseline] table of a scenario (``top``: scenario.py's reader of the top
    level, which checks each key against its field; ``error``: its ScenarioError). Returns
    the kernel's BaselineGains: the gain rule's values on ``vehicle`` with the user's
    overrides. Baselines run in sampled mode only."""
    if law != "batista2009" and mode != "sampled":
        raise error(f"controller.law: {law!r} runs in sampled mode only (it sees the USBL "
                    "fix as a vehicle does); set simulation.mode = \"sampled\", or use "
                    "law = \"batista2009\"")
    from .autopilot import DesignError

    sec = top.sub("baseline")
    given = {key: sec.get(key) for key in BASELINE_KEYS}
    sec.finish()
    channels = [plane for plane, keys in (("heading", HEADING_KEYS), ("pitch", PITCH_KEYS))
                if any(given[k] is None for k in keys)] if law != "batista2009" else []
    try:
        values = design_gains(vehicle, Vd, control_period, channels)
    except DesignError as exc:
        raise error(str(exc)) from None
    values.update({k: v for k, v in given.items() if v is not None})
    out = {field: float(values.get(key, 0.0)) for key, (field, *_) in BASELINE_KEYS.items()}
    out["max_pitch"] = float(np.deg2rad(out["max_pitch"]))
    out["max_crab"] = float(np.deg2rad(out["max_crab"]))
    return BaselineGains(Vd=float(Vd), surge_ff_lin=float(vehicle.linear_damping[0]),
                         surge_ff_quad=float(vehicle.quadratic_damping[0]), **out)


def default_baseline_gains():
    """Placeholder gains for LoopConfigs built without a scenario (the paper's law)."""
    return BaselineGains(*([0.0] * len(BaselineGains._fields)))


def gains_used(g):
    """Every gain a baseline flies with (designed or given), as the [baseline] keys say them
    (degrees where the key is in degrees): for compare.json and the report."""
    out = {}
    for key, (field, *_rest) in BASELINE_KEYS.items():
        v = float(getattr(g, field))
        out[key] = float(np.rad2deg(v)) if key.endswith("_deg") else v
    return out


# ---------------------------------------------------------------- the kernel


@njit
def wrap_angle(a):
    """a in [-π, π)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit
def _clip(x, lim):
    return lim if x > lim else (-lim if x < -lim else x)


@njit
def _saturated(tau, i, s):
    return s.saturate and (tau > s.max_tau[i] or tau < -s.max_tau[i])


@njit
def reference_filter(state, k, cmd, start, T, w, wrap):
    """A reference model on a guidance command (Fossen 2021's second-order reference filter,
    critically damped; in the role of MSS's LOSobserver on LOS commands): the filtered angle
    a and rate ȧ follow ä + 2 ω ȧ + ω² a = ω² c, exact over the control period T with the
    command c held (x = [a - c, ȧ] evolves by e^{AT} = e^{-ωT} [[1 + ωT, T], [-ω²T, 1 - ωT]]).
    ``state[k]`` = a, ``state[k + 1]`` = ȧ; started on the first call at ``start`` (the
    vehicle's own angle, at rest), so a step in the command is followed smoothly; ``wrap``:
    an angle on the circle (a - c taken in [-π, π)). ``w`` = 0: the command itself, rate 0.
    Returns (a, ȧ) at this instant and advances the state over T."""
    if w <= 0.0:
        return cmd, 0.0
    if state[S_SET] < 1.5:  # the first instant: the filter starts at the vehicle, at rest
        state[k] = start
        state[k + 1] = 0.0
    a, rate = state[k], state[k + 1]
    dev = -wrap_angle(cmd - a) if wrap else a - cmd
    decay = np.exp(-w * T)
    dev_next = decay * ((1.0 + w * T) * dev + T * rate)
    state[k + 1] = decay * (-w * w * T * dev + (1.0 - w * T) * rate)
    state[k] = wrap_angle(cmd + dev_next) if wrap else cmd + dev_next
    return a, rate


@njit
def path_errors(r, t):
    """Along-, cross- and vertical-track errors (x_e, y_e, z_e) of the vehicle from the line
    through the target with unit direction ``t`` (NED); ``r``: vehicle-to-target, NED.
    Also returns the line's azimuth π_h and elevation π_v (positive climbing)."""
    pi_h = np.arctan2(t[1], t[0])
    pi_v = np.arctan2(-t[2], np.sqrt(t[0] * t[0] + t[1] * t[1]))
    ch, sh, cv, sv = np.cos(pi_h), np.sin(pi_h), np.cos(pi_v), np.sin(pi_v)
    a = -(ch * r[0] + sh * r[1])  # R_z(π_h)ᵀ (p - p_t), p - p_t = -r
    b = sh * r[0] - ch * r[1]
    c = -r[2]
    return cv * a - sv * c, b, sv * a + cv * c, pi_h, pi_v


@njit
def baseline_step(law, e, v_r, omega, R, T, g, state, s):
    """One control instant of a baseline: the fix or prediction ``e`` (body, m), DVL ``v_r``,
    gyro ``omega`` (tuples), AHRS ``R`` (body to NED), control period ``T``, gains ``g``
    (BaselineGains), the controller ``state`` (N_BASELINE_STATE, advanced over T in place),
    ``s`` the SensorConfig (saturation limits, for anti-windup).
    Returns (tau, z): tau = (τ_u, τ_p, τ_q, τ_r); z = (ũ, ψ̃, θ̃, y_e, z_e, horizontal state,
    vertical state, x_e), what the log's z columns carry for a baseline."""
    # Target direction in NED, r = R e.
    r = (R[0, 0] * e[0] + R[0, 1] * e[1] + R[0, 2] * e[2],
         R[1, 0] * e[0] + R[1, 1] * e[1] + R[1, 2] * e[2],
         R[2, 0] * e[0] + R[2, 1] * e[1] + R[2, 2] * e[2])
    if state[S_SET] < 0.5:  # the start-to-target line, fixed at the first instant
        n = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        for i in range(3):
            state[S_LINE + i] = r[i] / n
        state[S_SET] = 1.0
    line = (state[S_LINE], state[S_LINE + 1], state[S_LINE + 2])
    x_e, y_e, z_e, pi_h, pi_v = path_errors(r, line)
    delta = g.lookahead
    gh, gv = state[S_H], state[S_V]

    rng = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if law != LAW_PURE_PURSUIT and state[S_TERMINAL] < 0.5 and (
            rng < g.acceptance_radius or -x_e < g.acceptance_radius):
        state[S_TERMINAL] = 1.0  # the terminal phase, latched: pursuit of the fix
    if law == LAW_PURE_PURSUIT or state[S_TERMINAL] > 0.5:
        psi_d = np.arctan2(r[1], r[0])
        theta_d = np.arctan2(-r[2], np.sqrt(r[0] * r[0] + r[1] * r[1]))
    elif law == LAW_ILOS:
        psi_d = pi_h - np.arctan((y_e + g.kappa * gh) / delta)
        theta_d = pi_v + np.arctan((z_e + g.kappa * gv) / delta)
        hy = y_e + g.kappa * gh
        hz = z_e + g.kappa * gv
        state[S_H] = gh + T * delta * y_e / (delta * delta + hy * hy)
        state[S_V] = gv + T * delta * z_e / (delta * delta + hz * hz)
    else:  # LAW_ALOS
        psi_d = pi_h - gh - np.arctan(y_e / delta)
        theta_d = pi_v + gv + np.arctan(z_e / delta)
        state[S_H] = _clip(gh + T * g.gamma * delta / np.sqrt(delta * delta + y_e * y_e) * y_e,
                           g.max_crab)
        state[S_V] = _clip(gv + T * g.gamma * delta / np.sqrt(delta * delta + z_e * z_e) * z_e,
                           g.max_crab)
    if law != LAW_PURE_PURSUIT and state[S_TERMINAL] < 0.5 and x_e > 0.0:
        theta_d = -np.arctan(r[2] / delta)  # past the transponder: level at its depth (MSS)
    theta_d = _clip(theta_d, g.max_pitch)
    # Attitude from the AHRS (ZYX Euler angles of R).
    phi = np.arctan2(R[2, 1], R[2, 2])
    theta = -np.arcsin(max(-1.0, min(1.0, R[2, 0])))
    psi = np.arctan2(R[1, 0], R[0, 0])
    psi_f, r_f = reference_filter(state, S_PSI_F, psi_d, psi, T, g.ref_gain, True)
    theta_f, q_f = reference_filter(state, S_THETA_F, theta_d, theta, T, g.ref_gain, False)
    psi_err = wrap_angle(psi - psi_f)
    theta_err = theta - theta_f
    u_err = v_r[0] - g.Vd

    # Autopilots: surge PI + drag feed-forward, roll PD, and the heading and pitch state
    # feedback of autopilot.py on [sway or heave, rate error, angle error, its integral].
    tau_u = (g.surge_ff_lin + g.surge_ff_quad * abs(g.Vd)) * g.Vd \
        - g.surge_kp * u_err - g.surge_ki * state[S_IU]
    tau_p = -g.roll_kp * phi - g.roll_kd * omega[0]
    tau_q = (-g.pitch_kw * v_r[2] - g.pitch_kd * (omega[1] - q_f) - g.pitch_kp * theta_err
             - g.pitch_ki * state[S_ITHETA])
    tau_r = (-g.heading_kv * v_r[1] - g.heading_kd * (omega[2] - r_f) - g.heading_kp * psi_err
             - g.heading_ki * state[S_IPSI])
    # Conditional integration: an integrator holds while its channel is at its limit.
    if not _saturated(tau_u, 0, s):
        state[S_IU] += T * u_err
    if not _saturated(tau_q, 2, s):
        state[S_ITHETA] += T * theta_err
    if not _saturated(tau_r, 3, s):
        state[S_IPSI] += T * psi_err
    state[S_SET] = 2.0  # past the first instant (the filters have started)
    z = (u_err, psi_err, theta_err, y_e, z_e, gh, gv, x_e)
    return (tau_u, tau_p, tau_q, tau_r), z
