"""Datasheet units for the USBL noise (usbl.range_sigma_m, usbl.tdoa_sigma_s), the array
presets' geometry in docs/scenario-reference.md, and the nearest-key suggestion (issue 23)."""

import math
import tomllib

import numpy as np
import pytest

from usbl_homing.engine.runner import loop_config
from usbl_homing.scenario import (ARRAY_PRESET_GEOMETRY, ScenarioError, load_scenario,
                                  preset_text)
from usbl_homing.sensing.sensors import usbl_fix
from usbl_homing.model.usbl import ARRAY_PRESETS


def paper3(**usbl):
    """paper-3 (sampled, the paper's noise) as a dict, its [usbl] noise keys replaced."""
    data = tomllib.loads(preset_text("paper-3"))
    for key in ("range_time_sigma_s", "toa_sigma_s"):
        data["usbl"].pop(key)
    data["usbl"].update(usbl)
    return data


@pytest.mark.parametrize("sound_speed", [1500.0, 1480.0])
def test_range_sigma_is_the_sound_speed_times_the_travel_time_sigma(sound_speed):
    data = paper3(range_sigma_m=0.5)
    data.setdefault("array", {})["sound_speed_mps"] = sound_speed
    sc = load_scenario(data)
    assert sc.realism.range_time_sigma == 0.5 / sound_speed  # 0.5 m -> 3.33e-4 s at 1500 m/s


def test_tdoa_sigma_per_pair_is_sqrt2_per_receiver():
    sc = load_scenario(paper3(tdoa_sigma_s=2e-6))
    assert sc.realism.toa_sigma == pytest.approx(2e-6 / math.sqrt(2), rel=1e-15)
    assert sc.realism.toa_sigma == pytest.approx(1.41421356e-6, rel=1e-8)


def test_range_noise_of_the_fixes_is_range_sigma_m():
    """The fixes' range scatter (the simulator's own sensor, seeded) is the datasheet σ."""
    sc = load_scenario(paper3(range_sigma_m=0.5, toa_sigma_s=0.0))
    cfg = loop_config(sc)
    X = np.zeros(13)
    X[3] = 1.0  # level, at the origin
    target = np.array([300.0, 0.0, 40.0])
    rng = np.random.default_rng(7)
    ranges = np.array([np.linalg.norm(usbl_fix(X, -1.0, target, cfg.sensors, cfg.usbl,
                                               cfg.usbl_true, rng)[0]) for _ in range(4000)])
    true = np.linalg.norm(target - cfg.usbl.mount)
    assert abs(ranges.mean() - true) < 4 * 0.5 / math.sqrt(4000)
    # the sample std of 4000 normals is within 5 % of σ with probability > 0.999
    assert ranges.std(ddof=1) == pytest.approx(0.5, rel=0.05)


@pytest.mark.parametrize("new, old", [("range_sigma_m", "range_time_sigma_s"),
                                      ("tdoa_sigma_s", "toa_sigma_s")])
def test_a_datasheet_key_with_the_key_it_replaces_is_refused(new, old):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(paper3(**{new: 1e-6, old: 1e-6}))
    msg = str(exc.value)
    assert "\n" not in msg and f"usbl.{new}" in msg and f"usbl.{old}" in msg


def test_datasheet_keys_checked_like_the_others():
    with pytest.raises(ScenarioError, match=r"usbl\.range_sigma_m: must be >= 0"):
        load_scenario(paper3(range_sigma_m=-0.5))
    with pytest.raises(ScenarioError, match=r"usbl\.tdoa_sigma_s: must be a number"):
        load_scenario(paper3(tdoa_sigma_s="2 us"))
    # converted above the travel-time key's limit (1 s) at a slow assumed sound speed
    data = paper3(range_sigma_m=1400.0)
    data["array"]["sound_speed_mps"] = 1000.0
    with pytest.raises(ScenarioError, match=r"usbl\.range_sigma_m: 1400 makes "
                                            r"usbl\.range_time_sigma_s = 1\.4 s.*at most 1000 m"):
        load_scenario(data)


def test_datasheet_keys_refused_in_continuous_mode():
    data = tomllib.loads(preset_text("paper-1"))
    data["usbl"] = {"range_sigma_m": 0.5}
    with pytest.raises(ScenarioError, match=r"usbl\.range_sigma_m: used only in "
                                            r"simulation\.mode = \"sampled\""):
        load_scenario(data)


@pytest.mark.parametrize("typo, meant", [("rang_sigma_m", "range_sigma_m"),
                                         ("tdoa_sigma", "tdoa_sigma_s"),
                                         ("toa_sigma", "toa_sigma_s")])
def test_unknown_key_suggests_the_nearest(typo, meant):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(paper3(**{typo: 0.5}))
    assert f"usbl.{typo}: unknown key in usbl (did you mean {meant}?)" in str(exc.value)


def test_unknown_key_suggestion_elsewhere():
    data = tomllib.loads(preset_text("paper-1"))
    data["controler"] = {}
    with pytest.raises(ScenarioError, match=r"controler: unknown key at top level \(did you "
                                            r"mean controller\?\)"):
        load_scenario(data)
    data = tomllib.loads(preset_text("paper-1"))
    data["simulation"]["t_max"] = 10.0
    with pytest.raises(ScenarioError, match=r"did you mean t_max_s\?"):
        load_scenario(data)
    data = tomllib.loads(preset_text("paper-1"))
    data["simulation"]["zzzz"] = 1
    with pytest.raises(ScenarioError) as exc:
        load_scenario(data)
    assert "did you mean" not in str(exc.value)  # nothing near: no guess


def test_every_array_preset_geometry_documented_and_true():
    assert set(ARRAY_PRESET_GEOMETRY) == set(ARRAY_PRESETS)
    r = 0.3
    tet = ARRAY_PRESETS["tetrahedron4"](r)
    np.testing.assert_allclose(np.linalg.norm(tet, axis=1), r, rtol=1e-14)
    edges = [np.linalg.norm(tet[i] - tet[j]) for i in range(4) for j in range(i + 1, 4)]
    np.testing.assert_allclose(edges, r * math.sqrt(8 / 3), rtol=1e-14)
    np.testing.assert_allclose(sorted(tet[:, 0]), [-r / 3] * 3 + [r], rtol=1e-14)
    sharp = ARRAY_PRESETS["sharp17"](r)
    np.testing.assert_allclose(np.linalg.norm(sharp[1:, 1:], axis=1), r, rtol=1e-14)
    np.testing.assert_array_equal(sharp[1:, 0], 0.0)
    hemi = ARRAY_PRESETS["hemisphere17"](r)
    np.testing.assert_allclose(np.linalg.norm(hemi, axis=1), r, rtol=1e-14)
    polar = np.degrees(np.arccos(np.clip(hemi[:, 0] / r, -1, 1)))
    np.testing.assert_allclose(sorted(polar), [0] + [45] * 8 + [90] * 8, atol=1e-9)
