"""One place that decides how the hot path is compiled.

Every numerical kernel is a plain function over float64 arrays and scalars, decorated with
``njit`` from here: compiled by numba with an on-disk cache (``_cache``: in the user's cache
directory, one per version of the package's source), or left as pure Python when
``NUMBA_DISABLE_JIT=1`` (numba's own switch) for debugging.
"""

import numba
import numpy as np

from . import cache as _cache

_cache.install()  # compiled kernels kept across reinstalls (see _cache); before any decorating

njit = numba.njit(cache=True, nogil=True)

# For the plant's rates only: inlined at numba's IR level into their (single) call sites, so
# the innermost loop makes no calls and counts no references (2.3x faster RK4 step).
njit_inline = numba.njit(cache=True, nogil=True, inline="always")

# For functions that only compiled code calls: no CPython and C wrappers are compiled for
# them (a wrapper unboxing a record of arrays is a large part of a function's compile time:
# ~30 ms a function at least). Calling one from Python raises numba's error; fine uncompiled.
njit_internal = numba.njit(cache=True, nogil=True, no_cpython_wrapper=True,
                           no_cfunc_wrapper=True)


# NumPy's error model (x / 0 is ±inf or nan, no ZeroDivisionError check): loops without
# that branch compile to SIMD (lanes.py).
njit_simd = numba.njit(cache=True, nogil=True, error_model="numpy")


@numba.njit(cache=True, nogil=True, error_model="numpy", no_cpython_wrapper=True,
            no_cfunc_wrapper=True)
def quotient(a, b):
    """a / b with NumPy's semantics (x / 0 is ±inf or nan, no ZeroDivisionError), as the
    array divisions that scalar code replaces: a diverging run ends as "diverged"."""
    return a / b


def record(**fields):
    """A record holding copies of ``fields`` (scalars and fixed-shape arrays), as a 1-element
    record array: its item ``[0]`` reads ``.name`` in Python and in compiled code, where a
    call passes it as one pointer. A namedtuple of arrays is passed field by field (about 8
    machine words an array: the law's vehicle and gains are ~100 words a call, the fix's
    array as many; about 0.05 µs of each evaluation of the continuous loop)."""
    for name in fields:
        if hasattr(np.record, name):  # e.g. "flat": numpy's attribute would hide the field
            raise ValueError(f"record field {name!r} is a numpy.record attribute")
    dtype = np.dtype([(name, np.asarray(v).dtype, np.shape(v)) for name, v in fields.items()])
    out = np.zeros(1, dtype).view(np.recarray)
    for name, v in fields.items():
        out[name][0] = v
    return out


def record_of(parts, names=None):
    """A namedtuple of scalars and arrays (UsblArrays, SensorConfig, GainArrays,
    VehicleArrays) as a ``record`` of copies of its fields (``names``: those to keep,
    default all), which the kernels read as they read the namedtuple. The simulator builds
    them from its LoopConfig at each kernel call, so they always hold its values."""
    return record(**{name: getattr(parts, name) for name in (names or parts._fields)})


def _borrow_value(context, builder, ty, value):
    """``value`` of numba type ``ty`` with every array and numpy Generator in it (recursively
    through tuples and namedtuples) replaced by a view of the same memory that owns no
    reference."""
    from numba.core import types
    if isinstance(ty, types.Array):
        ary = context.make_array(ty)(context, builder, value=value)
        ary.meminfo = context.get_constant_null(types.MemInfoPointer(ty.dtype))
        ary.parent = context.get_constant_null(types.pyobject)
        return ary._getvalue()
    if isinstance(ty, types.NumPyRandomGeneratorType):  # its draws use the bit generator only
        from numba.core import cgutils
        gen = cgutils.create_struct_proxy(ty)(context, builder, value=value)
        gen.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
        gen.parent = context.get_constant_null(types.pyobject)
        return gen._getvalue()
    if isinstance(ty, types.BaseTuple) and len(ty) > 0:
        items = [_borrow_value(context, builder, t, builder.extract_value(value, i))
                 for i, t in enumerate(ty)]
        return context.make_tuple(builder, ty, items)
    return value


if numba.config.DISABLE_JIT:
    def borrowed(x):
        """Uncompiled: the value itself (see the compiled version)."""
        return x
else:
    from numba.extending import intrinsic

    @intrinsic
    def borrowed(typingctx, x):
        """``x`` (an array, a numpy Generator, or a record of arrays such as a LoopConfig or
        RunState) with its arrays and generators as views that own no reference: numba
        counts references of every array a function takes or passes on (an atomic add and
        subtract each: 58 % of a continuous step before), and skips the count of an array
        without an owner. The caller must
        keep the owner alive while the views are used: use it only on a kernel's arguments,
        or on arrays that the kernel still uses after its last use of the views."""
        def codegen(context, builder, signature, args):
            return _borrow_value(context, builder, signature.args[0], args[0])
        return x(x), codegen
