"""The former rotations module, kept importable for user code (examples/own_loop.py imports
``quat_to_rotmat`` from here): every name is ``geometry``'s, under its old name."""

from .core.geometry import (cross_arr as cross, dot as dot3, euler_zyx_from_rotmat,  # noqa: F401
                            euler_zyx_tuple, matTvec, matvec, minimal_rotation, norm as norm3,
                            quat_continuous, quat_derivative_body, quat_derivative_left,
                            quat_multiply, quat_normalize, quat_of_frame, quat_to_rotmat,
                            quat_to_rotmat_into, rotate_tuple, rotate_vector,
                            rotation_vector_to_rotmat, rotmat_entries, rotmat_from_euler_zyx,
                            rotmat_from_euler_zyx_into, rotmat_to_quat, skew)
