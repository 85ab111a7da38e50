"""Geometry, each operation once: 3-vectors, 3x3 matrices, skew matrices, unit quaternions
(Hamilton, scalar first) and ZYX Euler angles.

Two forms, one defined through the other:
- tuples of floats (the base form): numba keeps a tuple in registers, while every small
  NumPy array is a heap allocation, so the law, the observer and the sensors, which run once
  per control instant of every run, are written on these;
- arrays, for Python callers and the setup code: ``arr`` of the tuple form (``cross_arr``,
  ``matvec``, ``matTvec``, ``rotate_vector``, ``rotmat_to_quat`` ...).
``dot``, ``norm`` take either form. Only ``arr``, ``tup`` and the array forms may be called
from Python; the tuple helpers are compiled-only (``_jit.njit_internal``).

Conventions (pinned by tests against ``scipy.spatial.transform.Rotation``):
- ``q = [q0, qx, qy, qz]`` rotates body to NED: ``x_ned = R(q) x_body``;
- ``R_dot = R S(omega)`` for body rates (after eq. 1) gives ``q_dot = 1/2 q (x) [0, omega]``;
- Euler angles ``[roll, pitch, yaw]`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (Fossen's Rzyx,
  scipy ``from_euler('ZYX', [yaw, pitch, roll])``).
"""

import numpy as np

from .jit import njit, njit_inline, njit_internal, quotient


# -- 3-vectors -----------------------------------------------------------------------------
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


@njit
def dot(a, b):
    """aᵀb (tuples or arrays)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit
def norm(a):
    """|a| (a tuple or an array)."""
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit
def cross(a, b):
    """a × b = S(a) b, as a tuple (a, b tuples or arrays)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit
def cross_arr(a, b):
    """``cross`` as a new array."""
    return arr(cross(a, b))


# -- 3x3 matrices ----------------------------------------------------------------------------
@njit
def mv(A, x):
    """A x for a 3x3 array A, as a tuple."""
    return (A[0, 0] * x[0] + A[0, 1] * x[1] + A[0, 2] * x[2],
            A[1, 0] * x[0] + A[1, 1] * x[1] + A[1, 2] * x[2],
            A[2, 0] * x[0] + A[2, 1] * x[1] + A[2, 2] * x[2])


@njit
def mtv(A, x):
    """Aᵀ x for a 3x3 array A, as a tuple."""
    return (A[0, 0] * x[0] + A[1, 0] * x[1] + A[2, 0] * x[2],
            A[0, 1] * x[0] + A[1, 1] * x[1] + A[2, 1] * x[2],
            A[0, 2] * x[0] + A[1, 2] * x[1] + A[2, 2] * x[2])


@njit
def matvec(A, x):
    """``mv`` as a new array (a small loop beats a BLAS call at this size)."""
    return arr(mv(A, x))


@njit
def matTvec(A, x):
    """``mtv`` as a new array."""
    return arr(mtv(A, x))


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
def skew(x):
    """S(x) with S(x) y = x × y."""
    S = np.zeros((3, 3))
    S[0, 1] = -x[2]
    S[0, 2] = x[1]
    S[1, 0] = x[2]
    S[1, 2] = -x[0]
    S[2, 0] = -x[1]
    S[2, 1] = x[0]
    return S


# -- rotation vectors (Rodrigues) ------------------------------------------------------------
@njit
def rotate_tuple(phi, v):
    """exp(S(φ)) v by Rodrigues' formula: the rotation by |φ| about φ/|φ| (tuples)."""
    angle = norm(phi)
    if angle < 1e-300:
        return (v[0], v[1], v[2])
    k = (phi[0] / angle, phi[1] / angle, phi[2] / angle)
    c, sn = np.cos(angle), np.sin(angle)
    kxv = cross(k, v)
    kv = dot(k, v)
    return (v[0] * c + kxv[0] * sn + k[0] * kv * (1.0 - c),
            v[1] * c + kxv[1] * sn + k[1] * kv * (1.0 - c),
            v[2] * c + kxv[2] * sn + k[2] * kv * (1.0 - c))


@njit
def rotate_vector(phi, v):
    """``rotate_tuple`` as a new array."""
    return arr(rotate_tuple(phi, v))


@njit
def rotation_vector_to_rotmat(phi):
    """exp(S(φ)): its columns are ``rotate_tuple`` of the unit axes."""
    R = np.empty((3, 3))
    for j in range(3):
        e = (1.0 if j == 0 else 0.0, 1.0 if j == 1 else 0.0, 1.0 if j == 2 else 0.0)
        c = rotate_tuple(phi, e)
        for i in range(3):
            R[i, j] = c[i]
    return R


@njit
def minimal_rotation(a, b):
    """The smallest rotation taking unit vector a to unit vector b (about a × b)."""
    c = dot(a, b)
    axis = cross(a, b)
    s = norm(axis)
    if s < 1e-12:
        if c > 0.0:
            return np.eye(3)
        # Antiparallel: a half turn about any axis orthogonal to a.
        trial = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
        axis = cross(a, trial)
        n = norm(axis)
        return rotation_vector_to_rotmat(
            (np.pi * (axis[0] / n), np.pi * (axis[1] / n), np.pi * (axis[2] / n)))
    angle = np.arctan2(s, c)
    return rotation_vector_to_rotmat((axis[0] / s * angle, axis[1] / s * angle,
                                      axis[2] / s * angle))


# -- quaternions -----------------------------------------------------------------------------
@njit
def arr4(q):
    """A quaternion (any indexable of 4) as a new array."""
    out = np.empty(4)
    for i in range(4):
        out[i] = q[i]
    return out


@njit
def quat_multiply(a, b):
    """Hamilton product a ⊗ b, scalar first (a new array)."""
    out = np.empty(4)
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    return out


@njit_inline
def renormalize_quat_at(x, o, st):
    """The quaternion at x[o], x[o + st], x[o + 2 st], x[o + 3 st] divided by its norm, in
    place: the one renormalisation (after each RK4 step of every plant). A zero norm gives
    NaN (NumPy's x / 0, ``_jit.quotient``): the run then ends as "diverged". Strided
    (``st``: the lane count in lanes.py's block); inlined, so the lane loop stays SIMD."""
    n = np.sqrt(x[o] * x[o] + x[o + st] * x[o + st] + x[o + 2 * st] * x[o + 2 * st]
                + x[o + 3 * st] * x[o + 3 * st])
    for i in range(4):
        x[o + i * st] = quotient(x[o + i * st], n)


@njit
def quat_normalize(q):
    """q / |q| as a new array (``renormalize_quat_at``: NaN for a zero quaternion)."""
    out = arr4(q)
    renormalize_quat_at(out, 0, 1)
    return out


@njit_inline
def quat_rate_body(qw, qx, qy, qz, p, q, r):
    """q̇ = ½ q ⊗ [0, ω] for R_dot = R S(ω) (kinematics after eq. 1), as a 4-tuple;
    inlined into the plants' rates (the SIMD lane loop)."""
    return (0.5 * (-qx * p - qy * q - qz * r), 0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q - qx * r + qz * p), 0.5 * (qw * r + qx * q - qy * p))


@njit
def quat_derivative_body(q, omega):
    """``quat_rate_body`` as a new array."""
    return arr4(quat_rate_body(q[0], q[1], q[2], q[3], omega[0], omega[1], omega[2]))


@njit
def quat_derivative_left(q, omega_g):
    """q_dot = 1/2 D(ω_g) q for R_e_dot = S(ω_g) R_e, eq. (10)."""
    w = np.empty(4)
    w[0] = 0.0
    w[1] = omega_g[0]
    w[2] = omega_g[1]
    w[3] = omega_g[2]
    return 0.5 * quat_multiply(w, q)


@njit_inline
def rotmat_entries(w, x, y, z):
    """The nine entries (R00, R01, ..., R22, row by row) of the rotation matrix of the unit
    quaternion (w, x, y, z), body to NED; inlined into its callers (the plant's kinematics in
    the SIMD lane loop, the fix's geometry)."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


@njit_internal
def quat_to_rotmat_into(q, R):
    """Rotation matrix of a unit quaternion (body to NED) into the 3x3 array R; ``q`` any
    4-sequence (an array, or a tuple: nothing allocated)."""
    R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2] = \
        rotmat_entries(q[0], q[1], q[2], q[3])


@njit
def quat_to_rotmat(q):
    """Rotation matrix of a unit quaternion (body to NED)."""
    R = np.empty((3, 3))
    quat_to_rotmat_into((q[0], q[1], q[2], q[3]), R)  # the hot path's signature: compiled once
    return R


@njit
def quat_of_frame(c0, c1, c2):
    """The unit quaternion of the rotation matrix with columns c0, c1, c2 (tuples), by
    Shepperd's method, with q0 >= 0, as a 4-tuple."""
    R00, R10, R20 = c0[0], c0[1], c0[2]
    R01, R11, R21 = c1[0], c1[1], c1[2]
    R02, R12, R22 = c2[0], c2[1], c2[2]
    tr = R00 + R11 + R22
    if tr >= R00 and tr >= R11 and tr >= R22:
        s = 2.0 * np.sqrt(1.0 + tr)
        w, x, y, z = 0.25 * s, (R21 - R12) / s, (R02 - R20) / s, (R10 - R01) / s
    elif R00 >= R11 and R00 >= R22:
        s = 2.0 * np.sqrt(1.0 + R00 - R11 - R22)
        w, x, y, z = (R21 - R12) / s, 0.25 * s, (R01 + R10) / s, (R02 + R20) / s
    elif R11 >= R22:
        s = 2.0 * np.sqrt(1.0 + R11 - R00 - R22)
        w, x, y, z = (R02 - R20) / s, (R01 + R10) / s, 0.25 * s, (R12 + R21) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R22 - R00 - R11)
        w, x, y, z = (R10 - R01) / s, (R02 + R20) / s, (R12 + R21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = np.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


@njit
def rotmat_to_quat(R):
    """``quat_of_frame`` of a 3x3 rotation matrix, as a new array."""
    return arr4(quat_of_frame((R[0, 0], R[1, 0], R[2, 0]), (R[0, 1], R[1, 1], R[2, 1]),
                              (R[0, 2], R[1, 2], R[2, 2])))


@njit
def quat_continuous(q, q_ref):
    """Pick q or -q, whichever is nearer q_ref: both describe one rotation (Remark 1)."""
    if q[0] * q_ref[0] + q[1] * q_ref[1] + q[2] * q_ref[2] + q[3] * q_ref[3] < 0.0:
        return (-q[0], -q[1], -q[2], -q[3])
    return (q[0], q[1], q[2], q[3])


# -- Euler angles (ZYX) ----------------------------------------------------------------------
@njit
def euler_zyx_tuple(R):
    """(roll, pitch, yaw) (rad) of R = Rz(yaw) Ry(pitch) Rx(roll), as a tuple."""
    s = -R[2, 0]
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    return np.arctan2(R[2, 1], R[2, 2]), np.arcsin(s), np.arctan2(R[1, 0], R[0, 0])


@njit
def euler_zyx_from_rotmat(R):
    """``euler_zyx_tuple`` as a new array [roll, pitch, yaw] (rad)."""
    return arr(euler_zyx_tuple(R))


@njit
def rotmat_from_euler_zyx_into(rpy, R):
    """R = Rz(yaw) Ry(pitch) Rx(roll) for rpy = (roll, pitch, yaw) (rad), into the 3x3 R."""
    cr, sr = np.cos(rpy[0]), np.sin(rpy[0])
    cp, sp = np.cos(rpy[1]), np.sin(rpy[1])
    cy, sy = np.cos(rpy[2]), np.sin(rpy[2])
    R[0, 0] = cy * cp
    R[0, 1] = cy * sp * sr - sy * cr
    R[0, 2] = cy * sp * cr + sy * sr
    R[1, 0] = sy * cp
    R[1, 1] = sy * sp * sr + cy * cr
    R[1, 2] = sy * sp * cr - cy * sr
    R[2, 0] = -sp
    R[2, 1] = cp * sr
    R[2, 2] = cp * cr


@njit
def rotmat_from_euler_zyx(rpy):
    """``rotmat_from_euler_zyx_into`` a new 3x3 array."""
    R = np.empty((3, 3))
    rotmat_from_euler_zyx_into(rpy, R)
    return R
