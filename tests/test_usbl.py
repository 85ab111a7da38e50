"""Tests of usbl_homing.model.usbl: TDOA of eq. (3), the estimator (4)/(24), the spherical-wave
error bound, array presets and validation."""

import numpy as np
import pytest
import scipy.linalg

from usbl_homing.model.usbl import (ReceiverArray, estimate_position, hemisphere17, measure,
                              tdoa_plane_wave, tetrahedron4, times_of_arrival)
from usbl_homing.model.vehicle import ParameterError

N_CASES = 200
V_S = 1500.0


def random_unit_vectors(rng, n=N_CASES):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def user_array(rng, n=6, scale=0.2):
    return rng.normal(size=(n, 3)) * scale


def array_cases():
    rng = np.random.default_rng(30)
    return {
        "hemisphere17": hemisphere17(0.25),
        "tetrahedron4": tetrahedron4(0.3),
        "user6": user_array(rng),
    }


ARRAYS = array_cases()


def pairs_paper_order(n):
    """(1,2), (1,3), ..., (1,N), (2,3), ..., (N-1,N) of Section III, 0-based."""
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def tdoa_eq3(d, receivers, sound_speed):
    """Eq. (3) pair by pair: t_i - t_j = -[d_x(x_i-x_j) + d_y(y_i-y_j) + d_z(z_i-z_j)] / V_S."""
    return np.array([-(d[0] * (receivers[i, 0] - receivers[j, 0])
                       + d[1] * (receivers[i, 1] - receivers[j, 1])
                       + d[2] * (receivers[i, 2] - receivers[j, 2])) / sound_speed
                     for i, j in pairs_paper_order(len(receivers))])


# --- (a) eq. (3) -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(ARRAYS))
def test_tdoa_plane_wave_is_eq3_pair_by_pair(name):
    rec = ARRAYS[name]
    arr = ReceiverArray(rec, sound_speed_mps=V_S).arrays()
    rng = np.random.default_rng(31)
    n = len(rec)
    assert arr.H_R.shape == (n * (n - 1) // 2, 3)
    for d in random_unit_vectors(rng):
        rho = rng.uniform(1.0, 3000.0)
        np.testing.assert_allclose(tdoa_plane_wave(rho * d, arr), tdoa_eq3(d, rec, V_S),
                                   rtol=0, atol=1e-18)  # TDOA are ~1e-4 s


def test_H_R_rows_follow_paper_pair_order():
    rec = ARRAYS["user6"]
    H = ReceiverArray(rec).H_R
    expected = np.array([rec[i] - rec[j] for i, j in pairs_paper_order(len(rec))])
    np.testing.assert_array_equal(H, expected)


# --- (b) exact recovery with plane-wave TDOA ---------------------------------------------------


@pytest.mark.parametrize("name", list(ARRAYS))
@pytest.mark.parametrize("mount", [None, (1.2, 0.05, -0.1)], ids=["centre", "lever-arm"])
def test_estimator_recovers_plane_wave_position_exactly(name, mount):
    ra = ReceiverArray(ARRAYS[name], mount_m=mount, sound_speed_mps=1480.0,
                       measurement_model="plane-wave")
    arr = ra.arrays()
    m = np.zeros(3) if mount is None else np.asarray(mount)
    rng = np.random.default_rng(32)
    for d_true in random_unit_vectors(rng):
        rho_true = rng.uniform(2.0, 3000.0)
        e_body = rho_true * d_true
        delta, rho_a = measure(e_body, arr)
        assert rho_a == pytest.approx(np.linalg.norm(e_body - m), rel=1e-14)
        e, d, rho = estimate_position(delta, rho_a, arr)
        np.testing.assert_allclose(e, e_body, rtol=0, atol=1e-12 * rho_true)
        np.testing.assert_allclose(d, d_true, rtol=0, atol=1e-12)
        assert rho == pytest.approx(rho_true, rel=1e-12)


# --- (c) spherical-wave times of arrival ---------------------------------------------------------


@pytest.mark.parametrize("mount", [None, (1.2, 0.05, -0.1)], ids=["centre", "lever-arm"])
def test_spherical_times_of_arrival_and_tdoa(mount):
    rec = ARRAYS["hemisphere17"]
    c = 1480.0  # not the default, so the sound speed is seen to be used
    ra = ReceiverArray(rec, mount_m=mount, sound_speed_mps=c, measurement_model="spherical")
    arr = ra.arrays()
    m = np.zeros(3) if mount is None else np.asarray(mount)
    rng = np.random.default_rng(33)
    for d in random_unit_vectors(rng):
        e_body = rng.uniform(1.0, 2000.0) * d
        e_a = e_body - m
        t_ref = np.linalg.norm(e_a[None, :] - rec, axis=1) / c
        np.testing.assert_allclose(times_of_arrival(e_a, arr), t_ref, rtol=1e-15, atol=0)
        delta, rho_a = measure(e_body, arr)
        np.testing.assert_allclose(
            delta, [t_ref[i] - t_ref[j] for i, j in pairs_paper_order(len(rec))],
            rtol=0, atol=1e-18)
        assert rho_a == pytest.approx(np.linalg.norm(e_a), rel=1e-14)


def spherical_errors(ra, rng, n=N_CASES, rho_range=(50.0, 2000.0)):
    """|d̂ - d| (array frame, mount at the body origin) and the range, for random cases."""
    arr = ra.arrays()
    errs, rhos = [], []
    for d in random_unit_vectors(rng, n):
        rho = rng.uniform(*rho_range)
        _, d_hat, _ = estimate_position(*measure(rho * d, arr), arr)
        errs.append(np.linalg.norm(d_hat - d))
        rhos.append(rho)
    return np.array(errs), np.array(rhos)


@pytest.mark.parametrize("name", list(ARRAYS))
def test_spherical_direction_error_within_bound_and_bound_is_tight(name):
    ra = ReceiverArray(ARRAYS[name], measurement_model="spherical")
    errs, rhos = spherical_errors(ra, np.random.default_rng(34))
    bounds = np.array([ra.direction_error_bound(r) for r in rhos])
    ratio = errs / bounds
    assert np.all(ratio <= 1.0), f"bound violated: max ratio {ratio.max():.3g}"
    # Not vacuous: the worst case reaches at least 1 % of the bound (measured: ~0.11 for
    # hemisphere17, ~0.27 for tetrahedron4).
    assert ratio.max() >= 0.01, f"bound loose: max ratio {ratio.max():.3g}"
    assert np.all(errs > 0.0)  # the plane-wave model is not exact for a spherical wave


@pytest.mark.parametrize("rho", [0.1, 0.2, 0.25])
def test_direction_error_bound_is_valid_inside_the_array_radius(rho):
    ra = ReceiverArray(hemisphere17(0.25), measurement_model="spherical")
    arr = ra.arrays()
    d = np.array([0.6, 0.8, 0.0])
    err = np.linalg.norm(estimate_position(*measure(rho * d, arr), arr)[1] - d)
    assert ra.direction_error_bound(rho) >= err


def test_spherical_position_error_within_bound_with_lever_arm():
    """With a mount offset the estimator's position error is rho_a |d̂_a - d_a|, so
    |ê - e| <= rho_a * bound(rho_a)."""
    rec, mount = ARRAYS["hemisphere17"], np.array([1.2, 0.05, -0.1])
    arr_obj = ReceiverArray(rec, mount_m=mount, measurement_model="spherical")
    arr = arr_obj.arrays()
    rng = np.random.default_rng(35)
    for d in random_unit_vectors(rng):
        e_body = rng.uniform(50.0, 2000.0) * d
        delta, rho_a = measure(e_body, arr)
        e_hat, _, _ = estimate_position(delta, rho_a, arr)
        assert np.linalg.norm(e_hat - e_body) <= rho_a * arr_obj.direction_error_bound(rho_a)


@pytest.mark.parametrize("name", ["hemisphere17", "tetrahedron4"])
def test_spherical_direction_error_scales_as_one_over_range(name):
    ra = ReceiverArray(ARRAYS[name], measurement_model="spherical")
    arr = ra.arrays()
    rng = np.random.default_rng(36)
    rhos = np.geomspace(50.0, 2000.0, 8)
    for d in random_unit_vectors(rng, 50):
        errs = np.array([np.linalg.norm(estimate_position(*measure(r * d, arr), arr)[1] - d)
                         for r in rhos])
        slope = np.polyfit(np.log(rhos), np.log(errs), 1)[0]
        assert slope == pytest.approx(-1.0, abs=0.02)
        # rho * error tends to a constant, with an O(a / rho) correction (its coefficient
        # reaches ~10 for directions behind the hemisphere, where the leading term partly
        # cancels): from 500 m on it stays within 1 % of its value at 2000 m.
        far = rhos >= 500.0
        np.testing.assert_allclose(errs[far] * rhos[far], errs[-1] * rhos[-1], rtol=0.01)


# --- (d) presets -----------------------------------------------------------------------------------


@pytest.mark.parametrize("radius", [0.1, 0.25, 0.5])
def test_hemisphere17_geometry(radius):
    r = hemisphere17(radius)
    assert r.shape == (17, 3)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), radius, rtol=1e-14)
    assert np.all(r[:, 0] >= -1e-15 * radius)  # a hemisphere facing +x
    np.testing.assert_allclose(r[0], [radius, 0.0, 0.0], atol=1e-16)  # the pole
    dists = np.linalg.norm(r[:, None, :] - r[None, :, :], axis=2)
    assert np.min(dists[np.triu_indices(17, 1)]) > 0.1 * radius  # 17 distinct receivers
    np.testing.assert_allclose(r[:, 1:].sum(axis=0), 0.0, atol=1e-14)  # symmetric about x
    assert ReceiverArray(r).n_receivers == 17  # accepted: not coplanar


@pytest.mark.parametrize("radius", [0.1, 0.3])
def test_tetrahedron4_is_regular(radius):
    r = tetrahedron4(radius)
    assert r.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), radius, rtol=1e-14)
    dists = [np.linalg.norm(r[i] - r[j]) for i, j in pairs_paper_order(4)]
    # Edge of a regular tetrahedron inscribed in a sphere of radius R: R sqrt(8/3).
    np.testing.assert_allclose(dists, radius * np.sqrt(8.0 / 3.0), rtol=1e-14)
    np.testing.assert_allclose(r[0], [radius, 0.0, 0.0], atol=1e-16)
    np.testing.assert_allclose(r.mean(axis=0), 0.0, atol=1e-15)


# --- (e) validation ----------------------------------------------------------------------------------


def coplanar_cases():
    rng = np.random.default_rng(37)
    yz = np.column_stack([np.zeros(6), rng.normal(size=(6, 2)) * 0.2])
    # A tilted plane that misses the origin: n·r = 0.3.
    n = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    basis = scipy.linalg.null_space(n[None, :])
    tilted = 0.3 * n + rng.normal(size=(8, 2)) @ basis.T * 0.2
    line = np.outer(rng.normal(size=5), [0.3, -0.1, 0.2]) + [0.1, 0.0, 0.0]
    square = np.array([[0.0, 1, 1], [0.0, 1, -1], [0.0, -1, 1], [0.0, -1, -1]]) * 0.1
    return {"yz-plane": yz, "tilted-plane": tilted, "collinear": line, "square4": square}


@pytest.mark.parametrize("name", list(coplanar_cases()))
def test_coplanar_or_collinear_arrays_are_refused(name):
    with pytest.raises(ParameterError, match="coplanar") as info:
        ReceiverArray(coplanar_cases()[name])
    assert info.value.field == "array.receivers_m"


@pytest.mark.parametrize("kwargs, field", [
    (dict(receivers_m=tetrahedron4(0.2)[:3]), "array.receivers_m"),  # 3 receivers
    (dict(receivers_m=np.zeros((5, 2))), "array.receivers_m"),
    (dict(receivers_m=np.full((5, 3), np.nan)), "array.receivers_m"),
    (dict(sound_speed_mps=0.0), "array.sound_speed_mps"),
    (dict(sound_speed_mps=-1500.0), "array.sound_speed_mps"),
    (dict(sound_speed_mps=np.nan), "array.sound_speed_mps"),
    (dict(measurement_model="spherical-wave"), "array.measurement_model"),
    (dict(measurement_model="Plane-Wave"), "array.measurement_model"),
    (dict(mount_m=[0.0, 1.0]), "array.mount_position_m"),
])
def test_invalid_array_parameters_are_refused(kwargs, field):
    args = dict(receivers_m=hemisphere17(0.25))
    args.update(kwargs)
    with pytest.raises(ParameterError, match=field.replace(".", r"\.")) as info:
        ReceiverArray(**args)
    assert info.value.field == field


# --- (f) the direction matrix G of eq. (4) -------------------------------------------------------------


@pytest.mark.parametrize("name", list(ARRAYS))
@pytest.mark.parametrize("sound_speed", [1500.0, 1450.0])
def test_direction_matrix_is_minus_VS_pseudo_inverse(name, sound_speed):
    ra = ReceiverArray(ARRAYS[name], sound_speed_mps=sound_speed)
    H = ra.H_R
    G = ra.direction_matrix
    pinv = scipy.linalg.lstsq(H, np.eye(H.shape[0]))[0]  # H_R⁺, 3 x M
    scale = np.abs(G).max()
    np.testing.assert_allclose(G, -sound_speed * pinv, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(ra.arrays().G, G, rtol=0, atol=0)
    # G inverts eq. (3): G (-H_R d / V_S) = d for every d, i.e. G H_R = -V_S I.
    np.testing.assert_allclose(G @ H, -sound_speed * np.eye(3), rtol=0, atol=1e-9 * sound_speed)
    rng = np.random.default_rng(38)
    for d in random_unit_vectors(rng):
        np.testing.assert_allclose(G @ (-H @ d / sound_speed), d, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", list(ARRAYS))
def test_plane_wave_map_is_eqs_3_and_4_composed(name):
    """The continuous loop's noise-free plane-wave fix applies G B T to the direction (T d:
    the receivers' times, eq. 3): the identity up to rounding, for every valid array, and on
    random directions the same as (G B) t from the times one by one."""
    ra = ReceiverArray(ARRAYS[name], sound_speed_mps=1480.0)
    arr = ra.arrays()
    A = arr.plane_wave_map
    np.testing.assert_allclose(A, np.eye(3), rtol=0, atol=1e-12)
    rng = np.random.default_rng(12)
    for d in random_unit_vectors(rng):
        t = -(ra.receivers_m @ d) / 1480.0
        np.testing.assert_allclose(A @ d, arr.GB @ t, rtol=0, atol=1e-13)


@pytest.mark.parametrize("model", ["plane-wave", "spherical"])
def test_fix_from_arrival_times_equals_the_136_pair_estimator(model):
    """The continuous loop's fix (spherical: from the 17 times of arrival, (G B) t; plane
    wave: G B T d, ``test_plane_wave_map_is_eqs_3_and_4_composed``) against eq. (4) on the
    136 TDOA pairs, Δ = B t: the same fix up to rounding, over random geometries with a
    lever arm; and nothing but the scratch times is written."""
    from usbl_homing.model.usbl import fix_from_geometry
    rng = np.random.default_rng(31)
    arr = ReceiverArray(hemisphere17(0.25), np.array([1.2, 0.05, -0.1]), V_S, model).arrays()
    times = np.empty(17)
    for _ in range(N_CASES):
        e_body = rng.normal(size=3) * rng.uniform(5.0, 800.0)
        delta, rho_a = measure(e_body, arr)
        e_ref, d_ref, rho_ref = estimate_position(delta, rho_a, arr)
        e, d, rho = fix_from_geometry(e_body, arr, times)
        # spherical times (about ρ/V_S each) cancel in (G B) t as in t_i - t_j: rounding
        # of eps ρ / (V_S |Δ|) relative, about 1e-11 at 800 m for this 0.25 m array
        tol = 1e-12 if model == "plane-wave" else 1e-9
        np.testing.assert_allclose(e, e_ref, rtol=tol, atol=tol * rho_ref)
        np.testing.assert_allclose(d, d_ref, atol=tol)
        assert rho == pytest.approx(rho_ref, rel=1e-12)
        if model == "plane-wave":  # noise-free plane waves: the estimator is exact (eq. 4)
            np.testing.assert_allclose(e, e_body, rtol=1e-9, atol=1e-9 * rho_ref)


@pytest.mark.parametrize("name", list(ARRAYS))
def test_spherical_bound_derived_here(name):
    """The spherical-wave bound derived in the test, step by step, not taken from the package:
    (i) receiver r_i (|r_i| <= a) hears the transponder at e = ρd after |e - r_i|/c, and
    |e - r_i| - (ρ - dᵀr_i) = (|r_i|² - (dᵀr_i)²) / (|e - r_i| + ρ - dᵀr_i) lies in
    [0, a²/(2(ρ - a))], since the numerator is at most a² and the denominator at least
    2(ρ - a); (ii) so each TDOA differs from the plane-wave one of eq. (3) by at most
    b = a²/(2(ρ - a))/c, and the vector of M of them by at most √M b; (iii) eq. (4) is least
    squares with the matrix -H_R/c, whose pseudo-inverse has norm c/σ_min(H_R), so the
    unnormalised direction moves by at most √M a²/(2(ρ - a) σ_min(H_R)); (iv) for a unit d,
    |x/|x| - d| <= 2|x - d|. Each step is checked numerically; the bound is then the
    package's."""
    rec = np.asarray(ARRAYS[name], float)
    c = 1500.0
    ra = ReceiverArray(rec, sound_speed_mps=c, measurement_model="spherical")
    arr = ra.arrays()
    a = np.max(np.linalg.norm(rec, axis=1))
    pairs = pairs_paper_order(len(rec))
    H = np.array([rec[i] - rec[j] for i, j in pairs])
    smin = np.linalg.svd(H, compute_uv=False)[-1]
    rng = np.random.default_rng(37)
    worst = 0.0
    for d in random_unit_vectors(rng, 300):
        rho = rng.uniform(2.0 * a, 3000.0)
        e = rho * d
        path = np.linalg.norm(e[None, :] - rec, axis=1)
        excess = path - (rho - rec @ d)
        b_path = a * a / (2.0 * (rho - a))
        assert np.all(excess >= -1e-12) and np.all(excess <= b_path * (1 + 1e-9))  # (i)
        delta, _ = measure(e, arr)
        plane = np.array([-(rec[i] - rec[j]) @ d / c for i, j in pairs])
        assert np.linalg.norm(delta - plane) <= np.sqrt(len(pairs)) * b_path / c * (1 + 1e-9)
        x = np.linalg.lstsq(-H / c, delta, rcond=None)[0]  # (4), unnormalised
        assert np.linalg.norm(x - d) <= np.sqrt(len(pairs)) * b_path / smin * (1 + 1e-9)  # (iii)
        d_hat = estimate_position(delta, np.linalg.norm(e), arr)[1]
        np.testing.assert_allclose(d_hat, x / np.linalg.norm(x), atol=1e-12)
        bound = 2.0 * np.sqrt(len(pairs)) * b_path / smin
        assert np.linalg.norm(d_hat - d) <= bound  # (iv)
        assert ra.direction_error_bound(rho) == pytest.approx(bound, rel=1e-12)
        worst = max(worst, np.linalg.norm(d_hat - d) / bound)
    assert worst > 0.01  # not vacuous
