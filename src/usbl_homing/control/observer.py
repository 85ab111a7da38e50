"""Current observer, eq. (25) and Theorem 2.

State ``[ê (3), v̂_c (3)]`` in the body frame. Inputs: e from the USBL (eq. 24), the DVL's
water-relative velocity v_r and the gyro's ω. The estimation errors obey (26), and in NED,
z_obs = diag(R, R)[ẽ; ṽ_c] obeys ż_obs = [[-k_obs I, -I], [I, 0]] z_obs exactly.
"""

import numpy as np

from ..core.jit import njit, njit_internal
from ..core import geometry as G
from ..core.rk4 import rk4_pair


@njit_internal
def observer_rate(e_hat, vc_hat, e, v_r, omega, k_obs):
    """(25) on tuples: (ê̇, v̂̇_c)."""
    e_til = G.sub(e, e_hat)
    de = G.add(G.add(G.neg(G.add(v_r, vc_hat)), G.neg(G.cross(omega, e))),
               G.add(G.cross(omega, e_til), G.scale(k_obs, e_til)))
    dv = G.sub(G.neg(G.cross(omega, vc_hat)), e_til)
    return de, dv


@njit
def observer_derivative(xo, e, v_r, omega, k_obs):
    """ê̇ = -v_r - v̂_c - S(ω)e + [S(ω) + k_obs I](e - ê);  v̂̇_c = -S(ω)v̂_c - (e - ê)."""
    de, dv = observer_rate((xo[0], xo[1], xo[2]), (xo[3], xo[4], xo[5]), G.tup(e), G.tup(v_r),
                   G.tup(omega), k_obs)
    dxo = np.empty(6)
    dxo[0], dxo[1], dxo[2] = de
    dxo[3], dxo[4], dxo[5] = dv
    return dxo


@njit
def observer_step_t(a, b, e, v_r, omega, k_obs, dt):
    """Advance (25) over ``dt`` from ê = a, v̂_c = b and a sample of e, v_r, ω (tuples).
    Within the step, v_r and ω are held and e is predicted by its own kinematics
    ė = -v_r - v̂_c - S(ω)e (eq. before 25, with the estimate at the sample): holding e
    instead would bias v̂_c by O(k_obs ė dt). RK4 on the resulting linear system; returns
    (ê, v̂_c) as tuples."""
    e_rate = G.sub(G.neg(G.add(v_r, b)), G.cross(omega, e))
    e_mid = G.axpy(0.5 * dt, e_rate, e)
    e_end = G.axpy(dt, e_rate, e)
    return rk4_pair(_observer_stage_rate, a, b, dt, (e, e_mid, e_end, v_r, omega, k_obs))


@njit
def _observer_stage_rate(a, b, stage, args):
    """(25) at an RK4 stage of ``observer_step_t``: e at the step's start, middle or end."""
    e, e_mid, e_end, v_r, omega, k_obs = args
    e_s = e if stage == 0 else (e_mid if stage < 3 else e_end)
    return observer_rate(a, b, e_s, v_r, omega, k_obs)


@njit
def observer_step(xo, e, v_r, omega, k_obs, dt):
    """``observer_step_t`` on arrays: [ê, v̂_c] after ``dt`` as a new array."""
    a, b = observer_step_t((xo[0], xo[1], xo[2]), (xo[3], xo[4], xo[5]), G.tup(e),
                           G.tup(v_r), G.tup(omega), k_obs, dt)
    out = np.empty(6)
    for i in range(3):
        out[i] = a[i]
        out[3 + i] = b[i]
    return out


def error_system_matrix(k_obs):
    """A of the linear error system in the proof of Theorem 2."""
    I = np.eye(3)
    return np.block([[-k_obs * I, -I], [I, np.zeros((3, 3))]])
