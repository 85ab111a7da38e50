"""3-vectors as tuples of floats, for the compiled hot path.

Numba keeps a tuple in registers, while every small NumPy array is a heap allocation; the law,
the observer and the sensors run once per control instant of every run of a campaign, so
they are written on these helpers. ``arr(v)`` and ``tup(a)`` convert at the edges (and
may be called from Python); the others only from compiled code (``_jit.njit_internal``).
"""

import numpy as np

from ._jit import njit, njit_internal


@njit
def tup(a):
    return (a[0], a[1], a[2])


@njit
def arr(v):
    out = np.empty(3)
    out[0], out[1], out[2] = v[0], v[1], v[2]
    return out


@njit_internal
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit_internal
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit_internal
def scale(k, a):
    return (k * a[0], k * a[1], k * a[2])


@njit_internal
def axpy(k, a, b):
    """k a + b."""
    return (k * a[0] + b[0], k * a[1] + b[1], k * a[2] + b[2])


@njit_internal
def neg(a):
    return (-a[0], -a[1], -a[2])


@njit_internal
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit_internal
def cross(a, b):
    """a × b = S(a) b."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit_internal
def norm(a):
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit_internal
def mv(A, x):
    """A x for a 3x3 array A."""
    return (A[0, 0] * x[0] + A[0, 1] * x[1] + A[0, 2] * x[2],
            A[1, 0] * x[0] + A[1, 1] * x[1] + A[1, 2] * x[2],
            A[2, 0] * x[0] + A[2, 1] * x[1] + A[2, 2] * x[2])


@njit_internal
def mtv(A, x):
    """Aᵀ x for a 3x3 array A."""
    return (A[0, 0] * x[0] + A[1, 0] * x[1] + A[2, 0] * x[2],
            A[0, 1] * x[0] + A[1, 1] * x[1] + A[2, 1] * x[2],
            A[0, 2] * x[0] + A[1, 2] * x[1] + A[2, 2] * x[2])


@njit_internal
def row(A, i):
    return (A[i, 0], A[i, 1], A[i, 2])


@njit_internal
def rows(A):
    """A 3x3 array as a tuple of its rows (the matrices below)."""
    return ((A[0, 0], A[0, 1], A[0, 2]), (A[1, 0], A[1, 1], A[1, 2]), (A[2, 0], A[2, 1], A[2, 2]))


@njit_internal
def _mm_entry(A, B, i, j):
    return A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j]


@njit_internal
def mm(A, B):
    """A B for 3x3 matrices as tuples of rows."""
    return ((_mm_entry(A, B, 0, 0), _mm_entry(A, B, 0, 1), _mm_entry(A, B, 0, 2)),
            (_mm_entry(A, B, 1, 0), _mm_entry(A, B, 1, 1), _mm_entry(A, B, 1, 2)),
            (_mm_entry(A, B, 2, 0), _mm_entry(A, B, 2, 1), _mm_entry(A, B, 2, 2)))


@njit_internal
def det(M):
    """det M for a 3x3 matrix as a tuple of rows (the first row's cofactors)."""
    return (M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1])
            - M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0])
            + M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0]))


@njit_internal
def solve(A, b):
    """x with A x = b for a nonsingular 3x3 A (tuple of rows), by Cramer's rule."""
    d = det(A)
    x0 = det(((b[0], A[0][1], A[0][2]), (b[1], A[1][1], A[1][2]), (b[2], A[2][1], A[2][2])))
    x1 = det(((A[0][0], b[0], A[0][2]), (A[1][0], b[1], A[1][2]), (A[2][0], b[2], A[2][2])))
    x2 = det(((A[0][0], A[0][1], b[0]), (A[1][0], A[1][1], b[1]), (A[2][0], A[2][1], b[2])))
    return (x0 / d, x1 / d, x2 / d)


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
