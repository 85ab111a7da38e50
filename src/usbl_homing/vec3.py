"""3-vectors as tuples of floats, for the compiled hot path.

Numba keeps a tuple in registers, while every small NumPy array is a heap allocation; the law,
the observer and the sensors run once per control instant of every run of a campaign, so
they are written on these helpers. ``arr(v)`` and ``tup(a)`` convert at the edges.
"""

import numpy as np

from ._jit import njit


@njit
def tup(a):
    return (a[0], a[1], a[2])


@njit
def arr(v):
    out = np.empty(3)
    out[0], out[1], out[2] = v[0], v[1], v[2]
    return out


@njit
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit
def scale(k, a):
    return (k * a[0], k * a[1], k * a[2])


@njit
def axpy(k, a, b):
    """k a + b."""
    return (k * a[0] + b[0], k * a[1] + b[1], k * a[2] + b[2])


@njit
def neg(a):
    return (-a[0], -a[1], -a[2])


@njit
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit
def cross(a, b):
    """a × b = S(a) b."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit
def norm(a):
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit
def mv(A, x):
    """A x for a 3x3 array A."""
    return (A[0, 0] * x[0] + A[0, 1] * x[1] + A[0, 2] * x[2],
            A[1, 0] * x[0] + A[1, 1] * x[1] + A[1, 2] * x[2],
            A[2, 0] * x[0] + A[2, 1] * x[1] + A[2, 2] * x[2])


@njit
def mtv(A, x):
    """Aᵀ x for a 3x3 array A."""
    return (A[0, 0] * x[0] + A[1, 0] * x[1] + A[2, 0] * x[2],
            A[0, 1] * x[0] + A[1, 1] * x[1] + A[2, 1] * x[2],
            A[0, 2] * x[0] + A[1, 2] * x[1] + A[2, 2] * x[2])


@njit
def row(A, i):
    return (A[i, 0], A[i, 1], A[i, 2])


@njit
def rk4_combine(a, b, ka1, kb1, ka2, kb2, ka3, kb3, ka4, kb4, dt):
    """a + dt/6 (k1 + 2 k2 + 2 k3 + k4), and the same for b (tuples)."""
    c = dt / 6.0
    return ((a[0] + c * (ka1[0] + 2.0 * ka2[0] + 2.0 * ka3[0] + ka4[0]),
             a[1] + c * (ka1[1] + 2.0 * ka2[1] + 2.0 * ka3[1] + ka4[1]),
             a[2] + c * (ka1[2] + 2.0 * ka2[2] + 2.0 * ka3[2] + ka4[2])),
            (b[0] + c * (kb1[0] + 2.0 * kb2[0] + 2.0 * kb3[0] + kb4[0]),
             b[1] + c * (kb1[1] + 2.0 * kb2[1] + 2.0 * kb3[1] + kb4[1]),
             b[2] + c * (kb1[2] + 2.0 * kb2[2] + 2.0 * kb3[2] + kb4[2])))
