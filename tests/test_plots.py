"""Figures: the properties a reader relies on at a glance, checked on the artists themselves
against the run's log, the vehicle's limits and hand computations."""

import dataclasses

import numpy as np
import pytest

from usbl_homing.io import plots
from usbl_homing.campaigns.campaign import run_campaign
from usbl_homing.io.report import drawn_conditions, run_status
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import load_scenario, preset_text

CHANNELS = ("tau_u", "tau_p", "tau_q", "tau_r")


@pytest.fixture(scope="module")
def paper3():
    return simulate(load_scenario("paper-3"), seed=0)


@pytest.fixture(scope="module")
def paper2():
    return simulate(load_scenario("paper-2"))


def campaign_source(t_max=700.0):
    import tomllib
    return tomllib.loads(preset_text("monte-carlo").replace("t_max_s = 1500.0",
                                                            f"t_max_s = {t_max}"))


@pytest.fixture(scope="module")
def campaign():
    """16 runs of monte-carlo cut at 700 s: arrived, stopped-short and timeout runs."""
    # seed 0: 1 arrived, 14 stopped short, 1 timeout (the sampled law starting from its first fix)
    res = run_campaign(campaign_source(), 16, seed=0, workers=2, progress=False, sample=8)
    statuses = {r["status"] for r in res.rows}
    assert {"arrived", "stopped-short", "timeout"} <= statuses  # the mix the tests need
    return res


def by_gid(fig, gid):
    return [a for ax in fig.axes for a in ax.get_children() if a.get_gid() == gid]


def find_axis(fig, text):
    found = [a for a in fig.axes if text in a.get_ylabel() or text in a.get_xlabel()
             or a.get_title().startswith(text)]
    assert len(found) == 1, (text, [a.get_ylabel() for a in fig.axes])
    return found[0]


def assert_equal_scale(ax):
    """One metre is as long on the x axis as on the y axis of the drawn figure."""
    ax.figure.canvas.draw()
    (x0, y0), (x1, y1) = ax.transData.transform([[0.0, 0.0], [1.0, 1.0]])
    assert abs(x1 - x0) == pytest.approx(abs(y1 - y0), rel=1e-6)


def assert_equal_3d(ax3):
    ax3.figure.canvas.draw()
    spans = np.array([abs(np.diff(ax3.get_xlim3d())[0]), abs(np.diff(ax3.get_ylim3d())[0]),
                      abs(np.diff(ax3.get_zlim3d())[0])])
    box = np.asarray(ax3.get_box_aspect())
    np.testing.assert_allclose(spans / box, (spans / box)[0], rtol=1e-6)
    assert ax3.get_zlim3d()[0] > ax3.get_zlim3d()[1]  # depth drawn downward


def test_trajectory_views_equal_axes_markers_and_stop_radius(paper1):
    fig = plots.trajectory_figure(paper1)
    ax3 = next(a for a in fig.axes if a.name == "3d")
    assert_equal_3d(ax3)
    top = find_axis(fig, "top view")
    side = find_axis(fig, "side view")
    zoom = find_axis(fig, "final approach")
    for ax in (top, side, zoom):
        assert_equal_scale(ax)
    R = paper1.stop_radius_m
    target = np.asarray(paper1.target_ned)
    x, y, z = paper1["x"], paper1["y"], paper1["z"]
    # start and transponder markers where the log and the scenario put them (top: east, north)
    start = [a for a in top.collections if a.get_gid() == "start"]
    np.testing.assert_allclose(start[0].get_offsets()[0], [y[0], x[0]])
    tg = [a for a in top.collections if a.get_gid() == "target"]
    np.testing.assert_allclose(tg[0].get_offsets()[0], [target[1], target[0]])
    side_start = [a for a in side.collections if a.get_gid() == "start"][0]
    np.testing.assert_allclose(side_start.get_offsets()[0],
                               [np.hypot(target[0] - x[0], target[1] - y[0]), z[0]])
    # the stop radius: a circle of radius R about the transponder in the top view, the exact
    # half circle in the (horizontal distance, depth) views, a sphere in 3-D
    circle = [p for p in top.patches if p.get_gid() == "stop-radius"]
    assert len(circle) == 1 and circle[0].get_radius() == pytest.approx(R)
    np.testing.assert_allclose(circle[0].center, [target[1], target[0]])
    for ax, depth0 in ((side, target[2]), (zoom, 0.0)):
        line = [ln for ln in ax.lines if ln.get_gid() == "stop-radius"][0]
        h, d = line.get_data()
        np.testing.assert_allclose(np.hypot(h, d - depth0), R, rtol=1e-12)
    assert any(c.get_gid() == "stop-radius" for c in ax3.collections)
    # the final approach shows where the run ended: at the true range from the transponder
    end_h, end_d = [ln for ln in zoom.lines if ln.get_marker() == "o"][0].get_data()
    true_final = np.linalg.norm(target - paper1.final_state[0:3])
    assert np.hypot(end_h[0], end_d[0]) == pytest.approx(
        np.linalg.norm(target - [x[-1], y[-1], z[-1]]), rel=1e-12)
    assert true_final <= R * (1 + 1e-9)  # paper-1 arrives
    plots.close(fig)


def test_final_approach_marks_the_believed_transponder(paper3):
    """paper-3 (seed 0) stops short: the vehicle believed the transponder within the stop
    radius (range rho) while the truth was farther; the marker sits where it believed."""
    from scipy.spatial.transform import Rotation

    fig = plots.trajectory_figure(paper3)
    zoom = find_axis(fig, "final approach")
    mark = [c for c in zoom.collections if c.get_gid() == "believed-target"]
    assert len(mark) == 1
    qw, qx, qy, qz = (paper3[c][-1] for c in ("qw", "qx", "qy", "qz"))
    e = np.array([paper3[c][-1] for c in ("e_x", "e_y", "e_z")])
    p_end = paper3.columns("x", "y", "z")[-1]
    believed = p_end + Rotation.from_quat([qx, qy, qz, qw]).apply(e)
    target = paper3.target_ned
    np.testing.assert_allclose(mark[0].get_offsets()[0],
                               [np.hypot(*(believed - target)[:2]), (believed - target)[2]],
                               rtol=1e-9, atol=1e-9)
    assert np.linalg.norm(believed - p_end) == pytest.approx(paper3["rho"][-1], rel=1e-9)
    assert paper3.status_name == "stopped-short"
    assert "stopped-short" in fig.texts[0].get_text()
    plots.close(fig)


def test_inputs_one_per_panel_with_the_vehicles_limits(paper3):
    veh = load_scenario("paper-3").vehicle
    limits = [veh.max_force_N, *veh.max_torque_Nm]
    np.testing.assert_allclose(paper3.input_limits, limits)
    fig = plots.states_figure(paper3)
    for name, limit in zip(CHANNELS, limits):
        ax = find_axis(fig, rf"\{name}")
        shown = [ln for ln in ax.lines if ln.get_gid() is None
                 and len(ln.get_ydata()) == len(paper3["t"])
                 and "mean" not in str(ln.get_label())]
        assert len(shown) == 1  # one input per panel
        np.testing.assert_array_equal(shown[0].get_ydata(), paper3[name])
        levels = sorted(ln.get_ydata()[0] for ln in ax.lines if ln.get_gid() == "limit")
        assert levels == pytest.approx([-limit, limit])
        assert np.max(np.abs(paper3[name])) <= limit * (1 + 1e-12)  # saturation held
    # tau_q and tau_r of paper-3 hit their limits: both lines in view
    for name, limit in zip(CHANNELS[2:], limits[2:]):
        lo, hi = find_axis(fig, rf"\{name}").get_ylim()
        assert lo <= -limit and hi >= limit
    plots.close(fig)


def test_no_limit_lines_without_saturation(paper1):
    assert paper1.input_limits is None
    fig = plots.states_figure(paper1)
    assert by_gid(fig, "limit") == []
    plots.close(fig)


def test_y_limits_exclude_the_first_seconds_spike(paper1):
    """paper-1's tau_r starts at 7.7 kN m and settles within ±300 N m within seconds."""
    fig = plots.states_figure(paper1)
    ax = find_axis(fig, r"\tau_r")
    tau_r, t = paper1["tau_r"], paper1["t"]
    lo, hi = ax.get_ylim()
    assert tau_r.max() > 5 * np.percentile(tau_r, 99)  # there is a spike
    assert t[np.argmax(tau_r)] < 5.0
    assert hi < tau_r.max() and hi >= np.percentile(tau_r, 99)
    assert lo <= np.percentile(tau_r, 1)
    clipped = [ln for ln in ax.lines if ln.get_gid() == "clipped"]
    assert clipped and np.all(clipped[0].get_xdata() <= t[tau_r > hi].max())
    assert any("clipped" in txt.get_text() for txt in ax.texts)
    plots.close(fig)


def test_robust_limits_on_synthetic_signals():
    t = np.linspace(0, 100, 10001)
    smooth = np.sin(t / 10)
    lo, hi, clipped = plots.robust_limits(smooth)
    assert lo < smooth.min() and hi > smooth.max() and not clipped
    spiky = smooth.copy()
    spiky[:50] = 1000.0  # 0.5 % of the samples
    lo, hi, clipped = plots.robust_limits(spiky)
    assert clipped and hi < 1000.0 and hi >= np.percentile(spiky, 99)
    assert lo <= smooth.min()


def test_range_attitude_and_z_panels(paper3):
    fig = plots.states_figure(paper3)
    ax = find_axis(fig, "range")
    assert ax.get_yscale() == "log"
    true_range = np.linalg.norm(paper3.columns("x", "y", "z") - paper3.target_ned, axis=1)
    labels = {ln.get_label(): ln for ln in ax.lines}
    np.testing.assert_allclose(labels["true range"].get_ydata(), true_range, rtol=1e-9)
    np.testing.assert_array_equal(labels[r"believed $\rho$ (USBL)"].get_ydata(),
                                  paper3["rho"])
    stop = [ln for ln in ax.lines if ln.get_gid() == "stop-radius"]
    assert stop[0].get_ydata()[0] == pytest.approx(paper3.stop_radius_m)
    att = find_axis(fig, "attitude")
    assert {ln.get_label() for ln in att.lines} >= {"roll", "pitch", "yaw"}
    v2 = find_axis(fig, "$V_2$")
    assert v2.get_yscale() == "log"
    np.testing.assert_array_equal(v2.lines[0].get_ydata(), paper3["V2"])
    for text in ("$z_1", "$z_2$, $z_3$", "$z_4"):
        find_axis(fig, text)
    plots.close(fig)


def test_observer_figure_log_norms_and_transient(paper2):
    fig = plots.observer_figure(paper2)
    t = paper2["t"]
    e_norm = np.linalg.norm(paper2.columns("etil_n", "etil_e", "etil_d"), axis=1)
    v_norm = np.linalg.norm(paper2.columns("vc_n", "vc_e", "vc_d")
                            - paper2.columns("vc_hat_n", "vc_hat_e", "vc_hat_d"), axis=1)
    assert len(fig.axes) == 4 and all(a.get_yscale() == "log" for a in fig.axes)
    zooms = [a for a in fig.axes if a.get_xlim()[1] < 70]
    whole = [a for a in fig.axes if a.get_xlim()[1] >= t[-1]]
    assert len(zooms) == 2 and len(whole) == 2
    for ax in zooms + whole:
        y = ax.lines[0].get_ydata()
        ref = e_norm if "tilde e" in ax.get_ylabel() else v_norm
        n = len(y)
        np.testing.assert_allclose(np.nan_to_num(y), np.where(ref[:n] > 1e-300, ref[:n], 0.0))
    # the transient is visible in the zoom: Theorem 2's slow mode (k_obs = 10: 10 s) takes
    # |ṽ_c| down by about e^-3 over the first 30 s, more than a decade on the axis
    k30 = np.searchsorted(t, 30.0)
    assert 0.02 < v_norm[k30] / v_norm[0] < 0.1
    plots.close(fig)


def test_campaign_trajectories_markers_equal_axes_stop_radius(campaign):
    sc = load_scenario(campaign_source())
    fig = plots.campaign_trajectories_figure(campaign)
    assert_equal_3d(next(a for a in fig.axes if a.name == "3d"))
    top = find_axis(fig, "top view")
    for ax in (top, find_axis(fig, "side view"), find_axis(fig, "final approach")):
        assert_equal_scale(ax)
    starts = [c for c in top.collections if c.get_gid() == "start"][0].get_offsets()
    rows = {r["run"]: r for r in campaign.rows}
    expected = [[rows[k]["initial_position_ned_m_1"], rows[k]["initial_position_ned_m_0"]]
                for k in sorted(campaign.positions)]
    np.testing.assert_allclose(starts, expected)
    target = [c for c in top.collections if c.get_gid() == "target"][0].get_offsets()
    np.testing.assert_allclose(target, [[sc.target_ned[1], sc.target_ned[0]]])
    circle = [p for p in top.patches if p.get_gid() == "stop-radius"][0]
    assert circle.get_radius() == pytest.approx(sc.stop_radius)
    # colours by status: each status in the legend with its count
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    statuses = [run_status(rows[k]) for k in campaign.positions]
    for s in set(statuses):
        assert f"{s} ({statuses.count(s)})" in legend
    plots.close(fig)


def test_campaign_metrics_stop_radius_and_effort_per_channel(campaign):
    rows = campaign.rows
    fig = plots.campaign_metrics_figure(campaign)
    ax = find_axis(fig, "final true range")
    vline = [ln for ln in ax.lines if ln.get_gid() == "stop-radius"]
    assert len(vline) == 1 and vline[0].get_xdata()[0] == pytest.approx(rows[0]["stop_radius_m"])
    assert sum(p.get_height() for p in ax.patches) == len(rows)
    units = {"tau_u": "(N²·s)", "tau_p": "(N²·m²·s)", "tau_q": "(N²·m²·s)",
             "tau_r": "(N²·m²·s)"}
    for name, unit in units.items():
        ax = find_axis(fig, rf"\{name}^2")
        assert ax.get_xlabel().endswith(unit)
        effort = [r[f"control_effort.{name}"] for r in rows]
        assert sum(p.get_height() for p in ax.patches) == len(rows)
        assert min(p.get_x() for p in ax.patches) == pytest.approx(min(effort))
    assert not any("sum" in a.get_xlabel() for a in fig.axes)  # never summed over channels
    plots.close(fig)


def test_conditions_by_hand():
    """Direction of the current relative to the start-to-target path: 0 along it, ±180
    against, 90 when it flows to the right of the path (clockwise from north)."""
    def row(start, target, speed, direction):
        r = {"run": 0}
        for i in range(3):
            r[f"initial_position_ned_m_{i}"] = start[i]
            r[f"target_position_ned_m_{i}"] = target[i]
        return r | {"current_speed_mps": speed, "current_direction_deg": direction}

    rows = [row([0, 0, 0], [100, 0, 0], 0.5, 90.0),       # path north, current east
            row([0, 0, 0], [100, 0, 0], 0.5, 270.0),      # path north, current west
            row([0, 0, 10], [0, 100, 10], 0.7, 90.0),     # path east, current east
            row([0, 0, 0], [0, 100, 0], 0.7, 270.0),      # path east, current west
            row([0, 0, 0], [-30, -40, 120], 1.0, 45.0)]   # path bearing 233.13 deg
    cond = drawn_conditions(rows)
    np.testing.assert_allclose(cond["start_range_m"], [100, 100, 100, 100, 130])
    np.testing.assert_allclose(cond["current_speed_mps"], [0.5, 0.5, 0.7, 0.7, 1.0])
    rel = cond["current_relative_direction_deg"]
    np.testing.assert_allclose(rel[:3], [90, -90, 0], atol=1e-12)
    assert abs(rel[3]) == pytest.approx(180)
    bearing = np.rad2deg(np.arctan2(-40, -30)) % 360  # 233.13
    assert rel[4] == pytest.approx(45.0 - bearing + 360.0)


def test_conditions_fall_back_on_the_scenario():
    sc = load_scenario("paper-2")  # start [0, 0, 50], target [500, 500, 500], current [0, -1, 0]
    cond = drawn_conditions([{"run": 0, "reached": True}], sc)
    assert cond["start_range_m"][0] == pytest.approx(np.linalg.norm([500, 500, 450]))
    assert cond["current_speed_mps"][0] == pytest.approx(1.0)
    # path bearing 45 deg, current toward west (270 deg): 225 - 360 = -135
    assert cond["current_relative_direction_deg"][0] == pytest.approx(-135.0)


def test_conditions_figure_marks_the_runs_that_did_not_arrive(campaign):
    sc = load_scenario(campaign_source())
    fig = plots.campaign_conditions_figure(campaign)
    rows = campaign.rows
    cond = drawn_conditions(rows, sc)
    ax = find_axis(fig, "time to reach")
    for status in {run_status(r) for r in rows}:
        idx = [i for i, r in enumerate(rows) if run_status(r) == status]
        pts = [c for c in ax.collections if c.get_gid() == f"status-{status}"][0].get_offsets()
        t_expect = [rows[i]["time_to_reach_s"] if status == "arrived" else rows[i]["t_final"]
                    for i in idx]
        np.testing.assert_allclose(pts, np.column_stack([cond["start_range_m"][idx],
                                                         t_expect]))
    assert any(c.get_gid() == "status-stopped-short" for c in ax.collections)
    xlabels = " ".join(a.get_xlabel() for a in fig.axes)
    for text in ("start range", "current speed", "relative to the path"):
        assert text in xlabels
    plots.close(fig)


def test_campaign_figures_without_drawn_columns_use_the_scenario(campaign):
    """A campaign that draws nothing: the conditions are the scenario's own values."""
    keep = {"run", "seed", "reached", "status", "t_final", "time_to_reach_s",
            "final_true_range_m", "final_range_m", "stop_radius_m", "path_length_m"}
    rows = [{k: v for k, v in r.items() if k in keep or k.startswith("control_effort")}
            for r in campaign.rows]
    sc = load_scenario("paper-2")
    res = dataclasses.replace(campaign, rows=rows, positions={}, scenario=sc)
    figs = plots.campaign_figures(res)
    assert set(figs) == {"metrics", "conditions"}
    ax = find_axis(figs["conditions"], "time to reach")
    x = np.concatenate([c.get_offsets()[:, 0] for c in ax.collections])
    assert np.allclose(x, np.linalg.norm([500, 500, 450]))
    for f in figs.values():
        plots.close(f)


def test_conditions_of_polar_starts_match_the_drawn_positions():
    """A polar start (range and bearing about the target): the conditions from the row's
    polar columns equal those from the start position the run actually used."""
    import tomllib

    from usbl_homing.campaigns.campaign import flatten
    from usbl_homing.engine.runner import draw_random

    d = tomllib.loads(preset_text("monte-carlo"))
    d["random"].pop("initial_position_ned_m")
    d["random"]["start_range_m"] = {"uniform": [200.0, 400.0]}
    d["random"]["start_bearing_deg"] = {"uniform": [0.0, 360.0]}
    d["random"]["start_elevation_deg"] = {"uniform": [-10.0, 10.0]}
    sc = load_scenario(d)
    rng = np.random.default_rng(8)
    rows, actual = [], []
    for k in range(12):
        s2, drawn = draw_random(sc, rng)
        rows.append({"run": k, **flatten({"seed": k}, drawn)})
        start = np.asarray(s2.position0_ned)
        plain = {"run": k, "current_speed_mps": drawn["current_speed_mps"][0],
                 "current_direction_deg": drawn["current_direction_deg"][0]}
        for i in range(3):
            plain[f"initial_position_ned_m_{i}"] = start[i]
            plain[f"target_position_ned_m_{i}"] = s2.target_ned[i]
        actual.append(plain)
    polar, cartesian = drawn_conditions(rows, sc), drawn_conditions(actual)
    for key in polar:
        np.testing.assert_allclose(polar[key], cartesian[key], rtol=1e-9, atol=1e-9)
    assert np.ptp(polar["current_relative_direction_deg"]) > 90  # a real spread was tested
