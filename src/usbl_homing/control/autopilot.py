"""The baselines' heading and depth autopilots, designed on the vehicle's own coupled linear
model at V_d.

A PID designed on yaw alone (J_z ṙ + d_r r = τ_r) ignores the sway-yaw coupling of (2): the
Coriolis term S(ω) M v_r puts m_u V_d r into the sway equation and S(v_r) M v_r puts the Munk
moment (m_v - m_u) V_d v into yaw, which makes the reduced NPS AUV II open-loop unstable. Each
autopilot here is state feedback on its pair, with an integrator on the angle error:

    heading: x = [v_r, r, ψ - ψ_d, ∫(ψ - ψ_d)],  τ_r = -[k_v, k_d, k_p, k_i] x
    pitch:   x = [w_r, q, θ - θ_d, ∫(θ - θ_d)],  τ_q = -[k_w, k_d, k_p, k_i] x

The linear model (A, b) of each pair is the Jacobian of the package's own reduced plant
(vehicle.plant_derivative, eq. (2)) at level flight, v_r = [V_d, 0, 0], ω = 0, by central
differences with one Richardson step (exact for the bilinear Coriolis terms and for the
|v| v damping at v = 0; O(h²) for the righting moment's sin θ), with ψ̇ = r and θ̇ = q (the
kinematics (1) at level flight).
The gains place the four closed-loop eigenvalues at a fourth-order Bessel pattern scaled to
the channel's bandwidth ω_n (well damped, distinct: ζ = 0.62 and 0.96), computed by
scipy.signal.place_poles. ω_n is the yaw (pitch) rate's own open-loop rate d/J, as the
per-channel rule had it, raised to 0.05 rad/s where that is slower, and capped at
π / (10 T_c), a twentieth of the control rate. A design that cannot be made (a pair that is
not controllable, a closed loop that the sampled loop at T_c does not keep stable) is refused
with the reason: never a silent zero gain.
"""

import numpy as np

# Fourth-order Bessel poles for a unit bandwidth (the normalised pattern of a Bessel filter
# scaled to a unit natural frequency: Franklin, Powell and Emami-Naeini, Feedback Control of
# Dynamic Systems, the "Bessel prototype" pole table).
BESSEL4 = np.array([-0.6573 + 0.8302j, -0.6573 - 0.8302j, -0.9047 + 0.2709j,
                    -0.9047 - 0.2709j])
BESSEL2 = np.array([-0.8660 + 0.5j, -0.8660 - 0.5j])  # unit natural frequency, ζ = √3/2
MIN_BANDWIDTH = 0.05  # rad/s


class DesignError(ValueError):
    """An autopilot that cannot be designed: the message names the channel and why."""


def pair_model(vehicle, Vd, plane):
    """(A, b) of the linearised pair at level flight at V_d: ``plane`` "heading" for
    x = [v_r, r, ψ] and τ_r, "pitch" for x = [w_r, q, θ] and τ_q (SI, rad)."""
    from ..model.vehicle import plant_derivative

    veh = vehicle.arrays()
    x0 = np.zeros(13)
    x0[3] = 1.0  # level: q = [1, 0, 0, 0]
    x0[7] = Vd
    tau0 = np.zeros(4)
    vel, rate, tau_i = (8, 12, 3) if plane == "heading" else (9, 11, 2)
    h = 1e-6

    def rates(x, tau):
        d = plant_derivative(x, tau, veh, np.zeros(3))
        return np.array([d[vel], d[rate]])

    def jacobian(step):
        A = np.zeros((3, 3))
        for col, k in ((0, vel), (1, rate)):
            xp, xm = x0.copy(), x0.copy()
            xp[k] += step
            xm[k] -= step
            A[:2, col] = (rates(xp, tau0) - rates(xm, tau0)) / (2 * step)
        if plane == "pitch":  # the righting moment: θ about the body y axis
            qp = np.array([np.cos(step / 2), 0.0, np.sin(step / 2), 0.0])
            xp, xm = x0.copy(), x0.copy()
            xp[3:7] = qp
            xm[3:7] = qp * np.array([1.0, 0.0, -1.0, 0.0])
            A[:2, 2] = (rates(xp, tau0) - rates(xm, tau0)) / (2 * step)
        return A

    # Richardson's step: the central difference of the |v| v damping is exact but for a
    # term linear in the step (d |v|v / dv = 0 at v = 0, the difference gives q h), which
    # 2 D(h/2) - D(h) removes.
    A = 2.0 * jacobian(h / 2) - jacobian(h)
    A[2, 1] = 1.0  # ψ̇ = r, θ̇ = q at level flight
    tp, tm = tau0.copy(), tau0.copy()
    tp[tau_i] += 1.0
    tm[tau_i] -= 1.0
    b = np.zeros(3)
    b[:2] = (rates(x0, tp) - rates(x0, tm)) / 2.0  # linear in τ: exact
    return A, b


def augmented(A, b):
    """The pair with the integral of the angle error as a fourth state."""
    Aa = np.zeros((4, 4))
    Aa[:3, :3] = A
    Aa[3, 2] = 1.0
    return Aa, np.r_[b, 0.0]


def bandwidth(rate_damping, inertia, control_period):
    return float(min(max(rate_damping / inertia, MIN_BANDWIDTH),
                     np.pi / (10.0 * control_period)))


def target_poles(A, w):
    """The design's closed-loop eigenvalues: the pair's own velocity-rate modes (the
    eigenvalues of A's 2x2 block) with unstable or slow ones moved to -max(|λ|, MIN_BANDWIDTH)
    (a reflection: the least effort that stabilises, the limit of LQR with a costly input), and
    the angle and its integral at ω_n ζ = √3/2 (the second-order Bessel pair)."""
    modes = np.linalg.eigvals(A[:2, :2])
    kept = [complex(-max(abs(lam.real), MIN_BANDWIDTH), lam.imag) for lam in modes]
    angle = [w * BESSEL2[0], w * BESSEL2[1]]
    return np.array(kept + angle)


def design_pair(vehicle, Vd, control_period, plane):
    """The state-feedback gains of one pair: a dict with ``gains`` (k_vel, k_d, k_p, k_i),
    ``targets`` and ``closed_loop`` (the eigenvalues of A - b k, continuous time),
    ``open_loop`` (of the pair, A) and ``sampled_radius`` (the spectral radius of the loop
    with the command held over T_c). Raises DesignError with the reason."""
    from scipy.linalg import expm
    from scipy.signal import place_poles

    A, b = pair_model(vehicle, Vd, plane)
    Aa, ba = augmented(A, b)
    ctrb = np.column_stack([np.linalg.matrix_power(Aa, k) @ ba for k in range(4)])
    if np.linalg.matrix_rank(ctrb, tol=1e-9 * np.abs(ctrb).max()) < 4:
        raise DesignError(f"baseline {plane} autopilot: the linearised pair at V_d = {Vd:g} m/s "
                          "is not controllable from its torque; give the baseline's "
                          f"{plane}_* gains by hand")
    j = 2 if plane == "heading" else 1
    w = bandwidth(vehicle.linear_damping[3 + j], vehicle.J[j, j], control_period)
    targets = target_poles(A, w)
    k = place_poles(Aa, ba[:, None], targets).gain_matrix[0]
    closed = np.linalg.eigvals(Aa - np.outer(ba, k))
    # the sampled loop: x(n+1) = Φ x(n) + Γ u(n), u(n) = -k x(n), with a zero-order hold
    big = np.zeros((5, 5))
    big[:4, :4], big[:4, 4] = Aa * control_period, ba * control_period
    E = expm(big)
    radius = float(np.abs(np.linalg.eigvals(E[:4, :4] - np.outer(E[:4, 4], k))).max())
    if not (np.all(closed.real < 0) and radius < 1.0):
        raise DesignError(f"baseline {plane} autopilot: the designed loop is not stable held "
                          f"at simulation.control_period_s = {control_period:g} s (spectral "
                          f"radius {radius:.4g}); use a shorter control period")
    return {"gains": tuple(float(x) for x in k), "targets": targets, "closed_loop": closed,
            "open_loop": np.linalg.eigvals(A), "sampled_radius": radius, "bandwidth": w}
