"""Rotations: skew matrices, unit quaternions (Hamilton, scalar first), ZYX Euler angles.

Conventions (pinned by tests against ``scipy.spatial.transform.Rotation``):
- ``q = [q0, qx, qy, qz]`` rotates body to NED: ``x_ned = R(q) x_body``;
- ``R_dot = R S(omega)`` for body rates (after eq. 1) gives ``q_dot = 1/2 q (x) [0, omega]``;
- Euler angles ``[roll, pitch, yaw]`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (Fossen's Rzyx,
  scipy ``from_euler('ZYX', [yaw, pitch, roll])``).
"""

import numpy as np

from ._jit import njit, njit_inline, njit_internal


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


@njit
def cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit
def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit
def norm3(a):
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit
def matvec(A, x):
    """A x for a 3x3 matrix (a small loop beats a BLAS call at this size)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]
    return out


@njit
def matTvec(A, x):
    """Aᵀ x for a 3x3 matrix."""
    out = np.empty(3)
    for i in range(3):
        out[i] = A[0, i] * x[0] + A[1, i] * x[1] + A[2, i] * x[2]
    return out


@njit
def quat_multiply(a, b):
    """Hamilton product a ⊗ b, scalar first."""
    out = np.empty(4)
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    return out


@njit
def quat_normalize(q):
    return q / np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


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
def rotmat_to_quat(R):
    """Unit quaternion of a rotation matrix (Shepperd's method), returned with q0 >= 0."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    q = np.empty(4)
    if tr >= R[0, 0] and tr >= R[1, 1] and tr >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + tr)
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0.0:
        q = -q
    return quat_normalize(q)


@njit
def quat_of_frame(c0, c1, c2):
    """``rotmat_to_quat`` of the matrix with columns c0, c1, c2 (tuples), as a 4-tuple."""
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
def quat_continuous(q, q_ref):
    """Pick q or -q, whichever is nearer q_ref: both describe one rotation (Remark 1)."""
    if q[0] * q_ref[0] + q[1] * q_ref[1] + q[2] * q_ref[2] + q[3] * q_ref[3] < 0.0:
        return (-q[0], -q[1], -q[2], -q[3])
    return (q[0], q[1], q[2], q[3])


@njit
def quat_derivative_body(q, omega):
    """q_dot = 1/2 q ⊗ [0, ω] for R_dot = R S(ω) (kinematics after eq. 1)."""
    w = np.empty(4)
    w[0] = 0.0
    w[1] = omega[0]
    w[2] = omega[1]
    w[3] = omega[2]
    return 0.5 * quat_multiply(q, w)


@njit
def quat_derivative_left(q, omega_g):
    """q_dot = 1/2 D(ω_g) q for R_e_dot = S(ω_g) R_e, eq. (10)."""
    w = np.empty(4)
    w[0] = 0.0
    w[1] = omega_g[0]
    w[2] = omega_g[1]
    w[3] = omega_g[2]
    return 0.5 * quat_multiply(w, q)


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
    """[roll, pitch, yaw] (rad) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    out = np.empty(3)
    out[0], out[1], out[2] = euler_zyx_tuple(R)
    return out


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
    """R = Rz(yaw) Ry(pitch) Rx(roll) for rpy = [roll, pitch, yaw] (rad)."""
    R = np.empty((3, 3))
    rotmat_from_euler_zyx_into(rpy, R)
    return R


@njit
def rotation_vector_to_rotmat(phi):
    """exp(S(φ)) by Rodrigues' formula: the rotation by |φ| about φ/|φ|."""
    angle = norm3(phi)
    R = np.eye(3)
    if angle < 1e-300:
        return R
    k = phi / angle
    K = skew(k)
    # K² = k kᵀ - I for a unit axis k.
    s, c = np.sin(angle), 1.0 - np.cos(angle)
    for i in range(3):
        for j in range(3):
            R[i, j] += s * K[i, j] + c * (k[i] * k[j] - (1.0 if i == j else 0.0))
    return R


@njit
def rotate_vector(phi, v):
    """exp(S(φ)) v by Rodrigues' formula, without forming the matrix."""
    angle = norm3(phi)
    if angle < 1e-300:
        return v.copy()
    k = phi / angle
    c, s = np.cos(angle), np.sin(angle)
    kv = dot3(k, v)
    kxv = cross(k, v)
    out = np.empty(3)
    for i in range(3):
        out[i] = v[i] * c + kxv[i] * s + k[i] * kv * (1.0 - c)
    return out


@njit
def rotate_tuple(phi, v):
    """exp(S(φ)) v by Rodrigues' formula, on tuples."""
    angle = norm3(phi)
    if angle < 1e-300:
        return v
    k = (phi[0] / angle, phi[1] / angle, phi[2] / angle)
    c, sn = np.cos(angle), np.sin(angle)
    kxv = (k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0])
    kv = dot3(k, v)
    return (v[0] * c + kxv[0] * sn + k[0] * kv * (1.0 - c),
            v[1] * c + kxv[1] * sn + k[1] * kv * (1.0 - c),
            v[2] * c + kxv[2] * sn + k[2] * kv * (1.0 - c))


@njit
def minimal_rotation(a, b):
    """The smallest rotation taking unit vector a to unit vector b (about a × b)."""
    c = dot3(a, b)
    axis = cross(a, b)
    s = norm3(axis)
    if s < 1e-12:
        if c > 0.0:
            return np.eye(3)
        # Antiparallel: a half turn about any axis orthogonal to a.
        trial = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = cross(a, trial)
        axis = axis / norm3(axis)
        return rotation_vector_to_rotmat(np.pi * axis)
    return rotation_vector_to_rotmat(axis / s * np.arctan2(s, c))
