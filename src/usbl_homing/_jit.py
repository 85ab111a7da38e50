"""One place that decides how the hot path is compiled.

Every numerical kernel is a plain function over float64 arrays and scalars, decorated with
``njit`` from here: compiled by numba with an on-disk cache, or left as pure Python when
``NUMBA_DISABLE_JIT=1`` (numba's own switch) for debugging.
"""

import numba

njit = numba.njit(cache=True, nogil=True)

# For the plant's rates only: inlined at numba's IR level into their (single) call sites, so
# the innermost loop makes no calls and counts no references (2.3x faster RK4 step).
njit_inline = numba.njit(cache=True, nogil=True, inline="always")


# NumPy's error model (x / 0 is ±inf or nan, no ZeroDivisionError check): loops without
# that branch compile to SIMD (lanes.py).
njit_simd = numba.njit(cache=True, nogil=True, error_model="numpy")


@njit_simd
def quotient(a, b):
    """a / b with NumPy's semantics (x / 0 is ±inf or nan, no ZeroDivisionError), as the
    array divisions that scalar code replaces: a diverging run ends as "diverged"."""
    return a / b
