"""Load-time checks of a whole scenario, beyond each field's own range: what makes a run
meaningless (refused) or surprising (warned). Each message names the field, the value and
what would work.

- The integration step against the loop's fastest rates (RK4's stability limit on the
  negative real axis is 2.785; a zero-order-hold law that imposes ż = -λz at its instants is
  stable for λT < 2).
- A start inside the stop radius, or a stop radius (or R_min) not smaller than the start
  range: nothing would be tested.
- An array within a hair of coplanar; weight different from buoyancy (warnings).
"""

import warnings

import numpy as np

RK4_LIMIT = 2.785  # |λ dt| at the edge of RK4's stability region on the negative real axis
ZOH_LIMIT = 2.0  # λ T of forward-Euler-like sampling of ż = -λ z
ACCURACY = 0.5  # |λ dt| above which RK4 errs by more than ~4e-4 per step (warned)


class StepWarning(UserWarning):
    """An integration step that is stable but costs accuracy."""


class GeometryWarning(UserWarning):
    """A receiver array or vehicle that runs but degrades what the law sees or does."""


def error_system_rates(gains):
    """|λ| of the linearised Appendix E system at z = 0: ż1 = -k1 z1,
    ż3 = -½(K2 z3 + z4), ż4 = z3 - K3 z4 (z2 is second order). Returns (k1, |λ|max of the
    z3-z4 block)."""
    I = np.eye(3)
    A = np.block([[-0.5 * gains.K2, -0.5 * I], [I, -gains.K3]])
    return float(gains.k1), float(np.max(np.abs(np.linalg.eigvals(A))))


def fastest_rates(sc):
    """(name of the field, rate in 1/s, which step it limits) of the loop's fast modes."""
    k1, kz = error_system_rates(sc.gains)
    rates = [("controller.k1", k1, "law"), ("controller.K2 and K3 (Appendix E)", kz, "law")]
    if sc.current_mode == "observer":
        rates.append(("observer.k_obs", float(sc.k_obs), "observer"))
    v = sc.vehicle
    speed = sc.gains.desired_speed + float(np.linalg.norm(sc.current_ned))
    M = np.diag(v.M)
    J = np.diag(v.J)
    lin, quad = v.linear_damping, v.quadratic_damping
    # D(x) x linearised at cruise: (lin + 2 quad |x|) / inertia; surge at V_d, the rest at rest
    plant = np.concatenate([(lin[0:3] + 2.0 * quad[0:3] * np.array([speed, 0, 0])) / M,
                            lin[3:6] / J])
    names = ("X_u/m_u", "Y_v/m_v", "Z_w/m_w", "K_p/J_xx", "M_q/J_yy", "N_r/J_zz")
    k = int(np.argmax(plant))
    rates.append((f"vehicle.linear_damping ({names[k]})", float(plant[k]), "plant"))
    return rates


def check_steps(sc):
    """Refuse a step beyond the stability limit; warn where accuracy suffers."""
    from .scenario import ScenarioError

    for name, rate, kind in fastest_rates(sc):
        if kind != "law" or sc.mode == "continuous":
            # RK4 at dt integrates the plant (both modes) and the law (continuous mode)
            x = rate * sc.dt
            if x > RK4_LIMIT:
                raise ScenarioError(
                    f"simulation.dt_s: {name} = {rate:.4g} 1/s times dt = {sc.dt:g} s is "
                    f"{x:.3g}, beyond RK4's stability limit {RK4_LIMIT}; use dt_s <= "
                    f"{RK4_LIMIT / rate:.3g} s (or a slower {name.split(' ')[0]})")
            if x > ACCURACY:
                warnings.warn(f"simulation.dt_s: {name} = {rate:.4g} 1/s times dt = {sc.dt:g} s "
                              f"is {x:.3g}: stable, but RK4 errs noticeably (above "
                              f"{ACCURACY}); dt_s <= {ACCURACY / rate:.3g} s keeps it accurate",
                              StepWarning, stacklevel=4)
        if sc.mode == "sampled" and kind in ("law", "observer"):
            T = sc.control_period
            limit = ZOH_LIMIT if kind == "law" else RK4_LIMIT
            if rate * T > limit:
                raise ScenarioError(
                    f"simulation.control_period_s: {name} = {rate:.4g} 1/s times the control "
                    f"period {T:g} s is {rate * T:.3g}, beyond the sampled loop's limit "
                    f"{limit:g}; use control_period_s <= {limit / rate:.3g} s")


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
        from .sensors import direction_covariance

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
    from .scenario import ScenarioError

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
    from .scenario import ScenarioError
    from .simulation import COLUMNS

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
