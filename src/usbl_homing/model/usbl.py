"""USBL model, Section III: receiver arrays, times of arrival, TDOA (3), direction (4), position (24).

The array frame has the body axes; its acoustic centre sits at ``mount_m`` in the body frame
(a lever arm: the paper puts the array on the nose). Receiver positions ``r_i`` are relative to
that centre. Two measurement models:

- ``plane-wave`` (the paper's): TDOA from eq. (3) with the true direction from the array
  centre, exact range;
- ``spherical``: each receiver's time of arrival from the exact geometry, ``|e_a - r_i| / V_S``,
  so the plane-wave approximation becomes an error of the estimator.
"""

from collections import namedtuple
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..core import geometry as G
from ..core.jit import njit, njit_inline, quotient
from ..core.geometry import norm
from .vehicle import ParameterError

PLANE_WAVE = 0
SPHERICAL = 1
MEASUREMENT_MODELS = {"plane-wave": PLANE_WAVE, "spherical": SPHERICAL}

UsblArrays = namedtuple(
    "UsblArrays",
    ["receivers", "pair_i", "pair_j", "H_R", "G", "GB", "plane_wave_map", "mount", "sound_speed",
     "model"],
)


def receiver_pairs(n):
    """Pairs (1,2), (1,3), ..., (N-1,N) in the order of Section III (0-based)."""
    i, j = np.triu_indices(n, k=1)
    return i.astype(np.int64), j.astype(np.int64)


def hemisphere17(radius):
    """17 receivers on a hemisphere facing forward (+x): the pole, and two rings of 8 at 45°
    and 90° from the x-axis, equally spaced in azimuth (a 'semi-spherical symmetric' array)."""
    pts = [[radius, 0.0, 0.0]]
    for polar in (np.pi / 4, np.pi / 2):
        for k in range(8):
            az = k * np.pi / 4
            pts.append([radius * np.cos(polar), radius * np.sin(polar) * np.cos(az),
                        radius * np.sin(polar) * np.sin(az)])
    return np.array(pts)


def tetrahedron4(radius):
    """4 receivers at the vertices of a regular tetrahedron inscribed in a sphere of ``radius``,
    one vertex on +x."""
    a = np.arccos(-1.0 / 3.0)
    pts = [[1.0, 0.0, 0.0]]
    for k in range(3):
        az = 2 * np.pi * k / 3
        pts.append([np.cos(a), np.sin(a) * np.cos(az), np.sin(a) * np.sin(az)])
    return radius * np.array(pts)


def sharp17(radius):
    """A 'sharp-pointed' array (Section VI, discussion of simulation 3): one receiver at the
    tip on +x and 16 on the base circle of ``radius`` in the y-z plane. Against hemisphere17
    of the same radius it has more lateral baseline (smaller direction noise for targets near
    the x-axis) and less axial baseline (larger noise for targets far off the axis)."""
    pts = [[radius, 0.0, 0.0]]
    for k in range(16):
        az = k * np.pi / 8
        pts.append([0.0, radius * np.cos(az), radius * np.sin(az)])
    return np.array(pts)


ARRAY_PRESETS = {"hemisphere17": hemisphere17, "tetrahedron4": tetrahedron4, "sharp17": sharp17}


@dataclass(frozen=True, eq=False)
class ReceiverArray:
    """Receiver positions (N x 3, m, array frame = body axes) around the acoustic centre,
    the centre's mounting position in the body frame (m) and the sound speed (m/s)."""

    receivers_m: np.ndarray
    mount_m: np.ndarray = None
    sound_speed_mps: float = 1500.0
    measurement_model: str = "plane-wave"

    def __post_init__(self):
        r = np.asarray(self.receivers_m, dtype=float)
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 4 or not np.all(np.isfinite(r)):
            raise ParameterError("array.receivers_m", "must be at least 4 rows of 3 finite numbers")
        object.__setattr__(self, "receivers_m", r)
        mount = np.zeros(3) if self.mount_m is None else np.asarray(self.mount_m, dtype=float)
        if mount.shape != (3,) or not np.all(np.isfinite(mount)):
            raise ParameterError("array.mount_position_m", "must be 3 finite numbers")
        object.__setattr__(self, "mount_m", mount)
        c = float(self.sound_speed_mps)
        if not (np.isfinite(c) and c > 0.0):
            raise ParameterError("array.sound_speed_mps", f"must be > 0, got {c}")
        object.__setattr__(self, "sound_speed_mps", c)
        if self.measurement_model not in MEASUREMENT_MODELS:
            raise ParameterError("array.measurement_model",
                                 f"must be one of {sorted(MEASUREMENT_MODELS)}, "
                                 f"got {self.measurement_model!r}")
        # H_Q must be nonsingular: >= 4 receivers not all in one plane (Section III).
        s = self.singular_values
        if s[-1] <= 1e-9 * s[0]:
            raise ParameterError(
                "array.receivers_m",
                "the receivers are coplanar (or collinear): H_Q = H_Rᵀ H_R / V_S is singular, so "
                "eq. (4) cannot recover the direction; place at least 4 receivers off one plane",
            )

    @property
    def n_receivers(self):
        return self.receivers_m.shape[0]

    @property
    def pairs(self):
        return receiver_pairs(self.n_receivers)

    # Set-up is O(N²) in memory at most (H_R, G: one row or column per pair), never
    # O(N³): the N(N-1)/2 x N incidence matrix B of Δ = B t is never formed. Each product
    # is computed once (cached_property writes the instance's __dict__, frozen or not).
    @cached_property
    def H_R(self):
        """H_R = [r_x, r_y, r_z], one row r_i - r_j per pair (Section III)."""
        i, j = self.pairs
        return self.receivers_m[i] - self.receivers_m[j]

    @cached_property
    def singular_values(self):
        """The singular values of H_R: √N times those of the centred receivers C = r - r̄,
        since H_Rᵀ H_R = Σ_{i<j} (r_i - r_j)(r_i - r_j)ᵀ = N Cᵀ C (an N x 3 SVD, not
        N(N-1)/2 x 3)."""
        C = self.receivers_m - self.receivers_m.mean(axis=0)
        return np.sqrt(self.n_receivers) * np.linalg.svd(C, compute_uv=False)

    @cached_property
    def direction_matrix(self):
        """G = -H_Q⁻¹ H_Rᵀ, so that d = G Δ (eq. 4); computed once."""
        H = self.H_R
        H_Q = H.T @ H / self.sound_speed_mps
        return -np.linalg.solve(H_Q, H.T)

    @cached_property
    def times_map(self):
        """G B (3 x N), with B the pair-receiver incidence (Δ = B t): column k is the sum of
        G's columns of the pairs (k, j) minus those of the pairs (i, k), O(N²) sums."""
        i, j = self.pairs
        G = self.direction_matrix
        n = self.n_receivers
        return np.ascontiguousarray(np.stack([np.bincount(i, G[r], n) - np.bincount(j, G[r], n)
                                              for r in range(3)]))

    @property
    def radius_m(self):
        return float(np.max(np.linalg.norm(self.receivers_m, axis=1)))

    def direction_error_bound(self, rho):
        """Bound on |d̂ - d| from the plane-wave approximation at range ``rho`` (m) to the
        array centre, for exact spherical times of arrival.

        With a = max|r_i|, each receiver's path obeys 0 <= |e - r| - (ρ - dᵀr) <= a²/(2(ρ - a)),
        so every V_S·TDOA differs from eq. (3) by at most a²/(2(ρ - a)); least squares (4)
        amplifies a residual vector by at most ||H_R⁺||₂ = 1/σ_min(H_R), and normalising the
        estimate at most doubles the error.
        """
        a = self.radius_m
        M = self.H_R.shape[0]
        smin = self.singular_values[-1]
        rho = np.asarray(rho, dtype=float)
        with np.errstate(divide="ignore"):
            bound = np.where(rho > a, 2.0 * np.sqrt(M) * a * a / (2.0 * (rho - a)) / smin, np.inf)
        return bound if bound.ndim else float(bound)  # no bound inside the array (ρ <= a)

    def arrays(self):
        i, j = self.pairs
        G = np.ascontiguousarray(self.direction_matrix)
        GB = self.times_map  # Δ = B t: TDOA from times of arrival
        return UsblArrays(
            receivers=self.receivers_m.copy(), pair_i=i, pair_j=j, H_R=self.H_R,
            G=G, GB=GB, plane_wave_map=GB @ (-self.receivers_m / self.sound_speed_mps),
            mount=self.mount_m.copy(),
            sound_speed=self.sound_speed_mps,
            model=MEASUREMENT_MODELS[self.measurement_model],
        )


@njit_inline
def tdoa_plane_wave(e_a, usbl):
    """Δ = -H_R d / V_S (eq. 3 for every pair), d the direction of e_a."""
    d = e_a / norm(e_a)
    m = usbl.H_R.shape[0]
    delta = np.empty(m)
    for k in range(m):
        delta[k] = -(usbl.H_R[k, 0] * d[0] + usbl.H_R[k, 1] * d[1]
                     + usbl.H_R[k, 2] * d[2]) / usbl.sound_speed
    return delta


@njit_inline
def plane_wave_time(d, i, usbl):
    """Receiver i's time of arrival of a plane wave from direction d (unit, array frame),
    -dᵀr_i / V_S: eq. (3) per receiver (a common offset of the times cancels in every TDOA,
    the rows of B summing to 0)."""
    r = usbl.receivers
    return -(d[0] * r[i, 0] + d[1] * r[i, 1] + d[2] * r[i, 2]) / usbl.sound_speed


@njit_inline
def spherical_time(e_a, i, usbl):
    """Receiver i's exact one-way time from the transponder at e_a, |e_a - r_i| / V_S."""
    dx = e_a[0] - usbl.receivers[i, 0]
    dy = e_a[1] - usbl.receivers[i, 1]
    dz = e_a[2] - usbl.receivers[i, 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) / usbl.sound_speed


@njit_inline
def times_of_arrival(e_a, usbl):
    """t_i = |e_a - r_i| / V_S: exact one-way times from the transponder to each receiver."""
    n = usbl.receivers.shape[0]
    t = np.empty(n)
    for i in range(n):
        t[i] = spherical_time(e_a, i, usbl)
    return t


@njit_inline
def times_into(e_a, usbl, t):
    """Each receiver's time of arrival from a transponder at e_a (array frame), by the
    array's measurement model, into ``t`` (N): no allocation."""
    if usbl.model == PLANE_WAVE:
        n = np.sqrt(e_a[0] * e_a[0] + e_a[1] * e_a[1] + e_a[2] * e_a[2])
        d = (quotient(e_a[0], n), quotient(e_a[1], n), quotient(e_a[2], n))
        for i in range(t.shape[0]):
            t[i] = plane_wave_time(d, i, usbl)
    else:
        for i in range(t.shape[0]):
            t[i] = spherical_time(e_a, i, usbl)


@njit_inline
def fix_from_geometry(e_body, usbl, t):
    """The noise-free fix of a transponder at ``e_body`` (body frame), as
    ``estimate_position(*measure(e_body, usbl), usbl)`` up to rounding; tuples (e, d, ρ),
    nothing allocated. Spherical model: the receivers' times of arrival (``t``: N floats of
    scratch) in the G·B form of ``estimate_position_from_times``. Plane-wave model: the times
    are linear in the direction d, t = T d with T = -[r_i]ᵀ/V_S (eq. 3), so eqs. (3)-(4)
    compose to the 3x3 map G B T (``plane_wave_map``, the identity up to rounding for
    non-coplanar receivers), applied to d."""
    m = usbl.mount
    e_a = (e_body[0] - m[0], e_body[1] - m[1], e_body[2] - m[2])
    rho_a = np.sqrt(e_a[0] * e_a[0] + e_a[1] * e_a[1] + e_a[2] * e_a[2])
    if usbl.model == PLANE_WAVE:
        d = (quotient(e_a[0], rho_a), quotient(e_a[1], rho_a), quotient(e_a[2], rho_a))
        return position_from_direction_t(G.mv(usbl.plane_wave_map, d), rho_a, m)
    times_into(e_a, usbl, t)
    return position_from_direction_t(times_product(usbl.GB, t), rho_a, m)


@njit_inline
def tdoa_from_times(t, usbl):
    m = usbl.pair_i.shape[0]
    delta = np.empty(m)
    for k in range(m):
        delta[k] = t[usbl.pair_i[k]] - t[usbl.pair_j[k]]
    return delta


@njit
def measure(e_body, usbl):
    """What the array hears of a transponder at ``e_body`` (body frame, from the body origin):
    the TDOA vector and the range from the array's acoustic centre."""
    e_a = e_body - usbl.mount
    if usbl.model == PLANE_WAVE:
        delta = tdoa_plane_wave(e_a, usbl)
    else:
        delta = tdoa_from_times(times_of_arrival(e_a, usbl), usbl)
    return delta, norm(e_a)


@njit
def estimate_position(delta, rho_a, usbl):
    """e = ρ d with d = -H_Q⁻¹ H_Rᵀ Δ (eqs. 4 and 24), normalised to a unit vector (exact for
    plane-wave TDOA), then moved from the array centre to the body origin (known lever arm).
    Returns (e, d, ρ) about the body origin."""
    return position_from_direction(_times(usbl.G, delta), rho_a, usbl)


@njit
def estimate_position_from_times(t, rho_a, usbl):
    """``estimate_position`` from the times of arrival t themselves: G Δ = (G B) t with
    GB = G B precomputed (N instead of N(N-1)/2 terms; equal up to rounding)."""
    return position_from_direction(_times(usbl.GB, t), rho_a, usbl)


@njit_inline
def times_product(A, x):
    """A x for a 3 x K matrix, as a tuple (a loop: no BLAS, so no SciPy at run time)."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for k in range(x.shape[0]):
        s0 += A[0, k] * x[k]
        s1 += A[1, k] * x[k]
        s2 += A[2, k] * x[k]
    return (s0, s1, s2)


@njit_inline
def _times(A, x):
    """``times_product`` as an array."""
    s = times_product(A, x)
    out = np.empty(3)
    out[0], out[1], out[2] = s[0], s[1], s[2]
    return out


@njit_inline
def position_from_direction_t(d_a, rho_a, mount):
    """Normalise the direction, scale by the range, move to the body origin (the lever arm
    ``mount``): tuples (e, d, ρ)."""
    n = np.sqrt(d_a[0] * d_a[0] + d_a[1] * d_a[1] + d_a[2] * d_a[2])
    u = (quotient(d_a[0], n), quotient(d_a[1], n), quotient(d_a[2], n))
    e = (rho_a * u[0] + mount[0], rho_a * u[1] + mount[1], rho_a * u[2] + mount[2])
    rho = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    return e, (quotient(e[0], rho), quotient(e[1], rho), quotient(e[2], rho)), rho


@njit_inline
def position_from_direction(d_a, rho_a, usbl):
    """``position_from_direction_t`` on arrays: (e, d, ρ)."""
    e, d, rho = position_from_direction_t(d_a, rho_a, usbl.mount)
    e_out = np.empty(3)
    d_out = np.empty(3)
    for i in range(3):
        e_out[i] = e[i]
        d_out[i] = d[i]
    return e_out, d_out, rho
