"""The ocean current the plant sees, as the compiled loop reads it: samples [t, v_n, v_e, v_d]
turned into a piecewise cubic in NED (``current_pieces``); the loop evaluates it
(``engine.simulation.current_at``, ``current_derivatives``)."""

import numpy as np


def current_pieces(samples, interpolation="linear"):
    """The current as a piecewise cubic in NED for the compiled loop, from samples
    [t_k, v_n, v_e, v_d] (one row: a constant current). Row k holds [t_k, a0, a1, a2, a3]
    (each a 3-vector) with v_c(t) = a0 + a1 τ + a2 τ² + a3 τ³, τ = t - t_k, on [t_k, t_k+1);
    the last row holds the last sample (for ``cubic``, after the transition below), and the
    ends are held constant outside the samples.

    ``linear``: a2 = a3 = 0 (v_c is C⁰, its rate jumps at the samples). ``cubic``: the C²
    cubic spline through the samples with zero rate at the first and last one ("clamped"),
    joined to the held end values by three rows at each end (``_end_rows``, over the length
    of the end segment) that bring v̈_c to zero, so that v_c is C² over the whole time line
    (a held end after a clamped spline alone is only C¹: v̈_c jumped by m at the end samples
    and RK4 steps across them erred by about dt |m| / 6). The spline's second derivatives
    m_k solve the tridiagonal system h_{k-1} m_{k-1} + 2(h_{k-1} + h_k) m_k + h_k m_{k+1} =
    6(δ_k - δ_{k-1}), δ_k the slope of segment k, with δ_{-1} = δ_{N-1} = 0 (the clamped
    ends); solved in O(N) below."""
    samples = np.asarray(samples, dtype=float)
    t, y = samples[:, 0], samples[:, 1:4]
    n = t.size
    out = np.zeros((n, 13))
    out[:, 0] = t
    out[:, 1:4] = y
    if n == 1:
        return out
    h = np.diff(t)
    slope = np.diff(y, axis=0) / h[:, None]
    if interpolation == "linear":
        out[:-1, 4:7] = slope
        return out
    if interpolation != "cubic":
        raise ValueError(f"interpolation: must be 'linear' or 'cubic', got {interpolation!r}")
    # Tridiagonal system for m (n unknowns): sub a, diagonal b, super c, right-hand side r.
    a = np.zeros(n)
    b = np.zeros(n)
    c = np.zeros(n)
    a[1:] = h
    c[:-1] = h
    b[0] = 2.0 * h[0]
    b[-1] = 2.0 * h[-1]
    b[1:-1] = 2.0 * (h[:-1] + h[1:])
    padded = np.vstack([np.zeros(3), slope, np.zeros(3)])
    r = 6.0 * (padded[1:] - padded[:-1])
    for k in range(1, n):  # Thomas algorithm (diagonally dominant: no pivoting needed)
        f = a[k] / b[k - 1]
        b[k] -= f * c[k - 1]
        r[k] -= f * r[k - 1]
    m = np.empty((n, 3))
    m[-1] = r[-1] / b[-1]
    for k in range(n - 2, -1, -1):
        m[k] = (r[k] - c[k] * m[k + 1]) / b[k]
    hh = h[:, None]
    out[:-1, 4:7] = slope - hh * (2.0 * m[:-1] + m[1:]) / 6.0
    out[:-1, 7:10] = 0.5 * m[:-1]
    out[:-1, 10:13] = (m[1:] - m[:-1]) / (6.0 * hh)
    return np.vstack([_end_rows(t[0], y[0], m[0], h[0], True), out[:-1],
                      _end_rows(t[-1], y[-1], m[-1], h[-1], False)])


def _end_rows(t_end, y_end, m_end, span, before):
    """The cubic's C² way into (``before``) or out of the held end value: three segments of
    length L = span / 3 on which v̈_c runs linearly through m_end, -5/6 m_end, 1/3 m_end, 0
    (mirrored before the first sample), so that v_c, v̇_c and v̈_c are continuous at the
    sample and at the held value: ∫v̈_c = 0 (v̇_c returns to 0) and ∫(3L - τ)v̈_c = 0 (v_c
    returns to the sample). Rows as ``current_pieces``'; the last one holds y_end."""
    L = span / 3.0
    f = np.array([1.0, -5.0 / 6.0, 1.0 / 3.0, 0.0])[:, None] * m_end[None, :]
    if before:
        f = f[::-1]
    t0 = t_end - 3.0 * L if before else t_end
    rows = np.zeros((4 if not before else 3, 13))
    c, c_dot = y_end.copy(), np.zeros(3)
    for j in range(3):
        a2, a3 = 0.5 * f[j], (f[j + 1] - f[j]) / (6.0 * L)
        rows[j, 0] = t0 + j * L
        rows[j, 1:4], rows[j, 4:7], rows[j, 7:10], rows[j, 10:13] = c, c_dot, a2, a3
        c = c + L * (c_dot + L * (a2 + L * a3))
        c_dot = c_dot + L * (2.0 * a2 + 3.0 * L * a3)
    if not before:
        rows[3, 0] = t0 + 3.0 * L
        rows[3, 1:4] = y_end  # held from here: the sample itself
    return rows
