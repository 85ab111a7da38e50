"""The classical RK4 step, written once for every integrator of the package: the plants
(vehicle.py's reduced plant, plant_full), the continuous closed loop (simulation.py), the
observer (25) and the dead-reckoning predictor. The scaffold takes the rate function as an
argument and is inlined (numba IR) into each caller, where that argument is a known
compiled function (not inlined, a function taking another as an argument could not be
cached on disk: numba 0.68 reports "dynamic globals").

One exception: the strided SIMD block of lanes.py (``lanes.rk4_lanes``) writes the same
arithmetic with the loop over lanes innermost, because a rate function called once per lane
(through an argument) is not vectorised across lanes.
"""

from .jit import njit_inline
from .geometry import axpy, renormalize_quat_at


@njit_inline
def rk4_pair(rate, a, b, dt, args):
    """One RK4 step of a system in two 3-vectors (tuples) a, b: ``rate(a, b, stage, args)``
    returns (ȧ, ḃ) at stage 0 (the step's start), 1 and 2 (its middle), 3 (its end).
    Returns (a, b) after ``dt``."""
    h = 0.5 * dt
    ka1, kb1 = rate(a, b, 0, args)
    ka2, kb2 = rate(axpy(h, ka1, a), axpy(h, kb1, b), 1, args)
    ka3, kb3 = rate(axpy(h, ka2, a), axpy(h, kb2, b), 2, args)
    ka4, kb4 = rate(axpy(dt, ka3, a), axpy(dt, kb3, b), 3, args)
    c = dt / 6.0
    return ((a[0] + c * (ka1[0] + 2.0 * ka2[0] + 2.0 * ka3[0] + ka4[0]),
             a[1] + c * (ka1[1] + 2.0 * ka2[1] + 2.0 * ka3[1] + ka4[1]),
             a[2] + c * (ka1[2] + 2.0 * ka2[2] + 2.0 * ka3[2] + ka4[2])),
            (b[0] + c * (kb1[0] + 2.0 * kb2[0] + 2.0 * kb3[0] + kb4[0]),
             b[1] + c * (kb1[1] + 2.0 * kb2[1] + 2.0 * kb3[1] + kb4[1]),
             b[2] + c * (kb1[2] + 2.0 * kb2[2] + 2.0 * kb3[2] + kb4[2])))


@njit_inline
def rk4_inplace(rate, t, x, n, dt, k1_known, k1, k, acc, xt, args):
    """One RK4 step of x[:n] in place, then the quaternion x[3:7] renormalised
    (``geometry.renormalize_quat_at``). ``rate(t, x, out, args)`` writes ẋ into ``out``;
    ``k1``: ẋ at (t, x), already evaluated when ``k1_known`` (the continuous loop logs its
    first stage), else evaluated here; k, acc, xt: scratch (n), so nothing is allocated.
    x += dt/6 (k1 + 2 k2 + 2 k3 + k4)."""
    if not k1_known:
        rate(t, x, k1, args)
    h = 0.5 * dt
    for i in range(n):
        acc[i] = k1[i]
        xt[i] = x[i] + h * k1[i]
    for stage in range(3):  # k2, k3, k4
        rate(t + dt if stage == 2 else t + h, xt, k, args)
        if stage < 2:
            ahead = h if stage == 0 else dt
            for i in range(n):
                acc[i] += 2.0 * k[i]
                xt[i] = x[i] + ahead * k[i]
        else:
            for i in range(n):
                acc[i] += k[i]
    for i in range(n):
        x[i] += dt / 6.0 * acc[i]
    renormalize_quat_at(x, 3, 1)
