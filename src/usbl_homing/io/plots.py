"""Figures of a run and of a campaign, the equivalents of the paper's Figs. 4-10 and more.
The only module that imports matplotlib; functions return figures and never show them.

Conventions: NED positions (x north, y east, z down), depth drawn downward, equal axes in
every position view; artists a test (or a reader's script) may look for carry a ``gid``:
``"start"``, ``"target"``, ``"stop-radius"``, ``"limit"``, ``"clipped"``.
"""

import os

import matplotlib

if not os.environ.get("MPLBACKEND"):  # Jupyter's kernel sets its inline backend here
    matplotlib.use("Agg")  # files only: no display needed, none opened
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from .report import _vector, drawn_conditions, run_status  # noqa: E402

INPUTS = (("tau_u", r"$\tau_u$", "N"), ("tau_p", r"$\tau_p$", "N m"),
          ("tau_q", r"$\tau_q$", "N m"), ("tau_r", r"$\tau_r$", "N m"))
EFFORT_UNITS = {"tau_u": "N²·s", "tau_p": "N²·m²·s", "tau_q": "N²·m²·s", "tau_r": "N²·m²·s"}
STATUS_STYLE = {  # colour, marker
    "arrived": ("tab:blue", "o"),
    "stopped-short": ("tab:orange", "^"),
    "timeout": ("tab:red", "x"),
    "diverged": ("tab:purple", "s"),
    "interrupted": ("tab:gray", "."),
    "invalid": ("black", "d"),
    "not arrived": ("tab:red", "x"),  # rows written before runs had a status
}
ROBUST_PERCENTILES = (1.0, 99.0)
ZOOM_S = 60.0  # the observer figure's zoom on the transient
TREND_S = 10.0  # running mean drawn over noisy signals


def close(fig):
    plt.close(fig)


# ---------------------------------------------------------------- helpers

def column(traj, name):
    """A log column by name, or None when this log has no such column."""
    try:
        return np.asarray(traj[name], dtype=float)
    except (KeyError, ValueError, IndexError):
        return None


def robust_limits(values, percentiles=ROBUST_PERCENTILES, pad=0.1):
    """y-limits that keep the bulk of a signal readable: the given percentiles padded by
    ``pad`` of their span; on each side where the signal's extreme lies within one span of
    the percentile, the extreme instead. Returns (low, high, clipped) where ``clipped`` says samples lie outside."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return -1.0, 1.0, False
    lo, hi = np.percentile(v, percentiles)
    vmin, vmax = float(v.min()), float(v.max())
    span = hi - lo
    if span <= 0:
        span = max(abs(hi), 1e-12) * 0.2
    # each side: the extreme itself when it is within one span, else the percentile
    lo = vmin if vmin >= lo - span else lo
    hi = vmax if vmax <= hi + span else hi
    span = max(hi - lo, max(abs(hi), 1e-12) * 0.2)
    low, high = lo - pad * span, hi + pad * span
    return float(low), float(high), bool(vmin < low or vmax > high)


def _limited_axis(ax, t, y, limit=None, label=None, color=None, at_limit_s=None):
    """Plot y(t) with robust y-limits; draw ±limit (gid "limit") and keep it in view when it
    is within two robust spans of the data; mark samples beyond the view (gid "clipped").
    A noisy signal also gets its 10 s running mean; a dense one (a chattering or saturated
    input, whose raw trace would be a solid band) is drawn faintly under its 10 s mean and
    the 5-95 % band of each 10 s window (gid "band"). With a limit, the panel's title gives
    the share of the run spent at it (``at_limit_s``, the run's own metric, or else from the
    log with each sample held until the next)."""
    line, = ax.plot(t, y, lw=1.0, color=color, label=label)
    low, high, _ = robust_limits(y)
    mean = running_mean(t, y, TREND_S)
    if mean is not None and np.std(y - mean) > 0.1 * (high - low):
        outer = window_band(t, y, TREND_S)
        if np.std(y - mean) > 0.25 * (high - low) and outer is not None:
            line.set(alpha=0.2, lw=0.5, rasterized=True)
            inner = window_band(t, y, TREND_S, (25.0, 75.0))
            for (centres, lo, hi), alpha in ((outer, 0.35), (inner, 0.6)):
                ax.fill_between(centres, lo, hi, step="mid", color=color or "tab:blue",
                                alpha=alpha, lw=0, gid="band")
        # no legend over the data: the figure's title says what the black line is
        ax.plot(t, mean, lw=1.0, color="black", alpha=0.8, label=f"{TREND_S:.0f} s mean")
    if limit is not None and np.isfinite(limit) and len(t) > 1:
        if at_limit_s is None:
            held = np.diff(t)
            at_limit_s = float(held[np.abs(y[:-1]) >= limit * (1 - 1e-9)].sum())
        share = at_limit_s / max(float(t[-1] - t[0]), 1e-300)
        ax.set_title(f"at its limit {100 * share:.3g} % of the time ({at_limit_s:.4g} s)",
                     fontsize=8)
    note = []
    if limit is not None and np.isfinite(limit):
        span = high - low
        for s in (1.0, -1.0):
            ax.axhline(s * limit, color="tab:red", ls="--", lw=0.9, gid="limit")
        upper, lower = limit <= high + 2 * span, -limit >= low - 2 * span
        if upper:
            high = max(high, 1.04 * limit)
        if lower:
            low = min(low, -1.04 * limit)
        if not (upper or lower):
            note.append(f"limit ±{limit:.4g} off scale")
    _mark_clipped(ax, t, y, low, high, note)
    ax.set_ylim(low, high)


def _mark_clipped(ax, t, y, low, high, note=()):
    """Triangles on the frame where the signal leaves the view, and the peak in words."""
    note = list(note)
    for side, mask, marker in (("high", y > high, "^"), ("low", y < low, "v")):
        if np.any(mask):
            k = np.flatnonzero(mask)
            ax.plot(t[k], np.full(k.size, high if side == "high" else low), ls="none",
                    marker=marker, ms=5, color="tab:gray", clip_on=False, gid="clipped")
            peak = k[np.argmax(np.abs(y[k]))]
            note.append(f"clipped: {y[peak]:.4g} at t = {t[peak]:.1f} s")
    if note:
        ax.text(0.98, 0.04, "\n".join(note), transform=ax.transAxes, ha="right", va="bottom",
                fontsize=7, color="tab:gray", bbox=dict(fc="white", ec="none", alpha=0.8))


def _robust_multi(ax, t, series):
    """Several signals on one axis, limits robust over all of them."""
    low, high = np.inf, -np.inf
    for y, label in series:
        ax.plot(t, y, lw=1.0, label=label)
        lo, hi, _ = robust_limits(y)
        low, high = min(low, lo), max(high, hi)
    for y, _ in series:
        _mark_clipped(ax, t, y, low, high)
    ax.set_ylim(low, high)


def running_mean(t, y, window_s):
    """Centred running mean of y over ``window_s`` seconds (shorter windows at the ends), or
    None when the window holds fewer than 3 samples."""
    y = np.asarray(y, dtype=float)
    if y.size < 3:
        return None
    step = float(np.median(np.diff(t)))
    half = int(round(window_s / step / 2)) if step > 0 else 0
    if half < 1:
        return None
    c = np.concatenate([[0.0], np.cumsum(y)])
    k = np.arange(y.size)
    lo, hi = np.maximum(k - half, 0), np.minimum(k + half + 1, y.size)
    return (c[hi] - c[lo]) / (hi - lo)


def window_band(t, y, window_s, percentiles=(5.0, 95.0)):
    """The given percentiles of y in consecutive windows of ``window_s`` seconds: (window
    centres, low, high), or None when there are fewer than two windows."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    edges = np.arange(t[0], t[-1] + window_s, window_s)
    if edges.size < 3:
        return None
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, edges.size - 2)
    bounds = np.searchsorted(k, np.arange(edges.size))  # k is sorted: windows are slices
    keep = [j for j in range(edges.size - 1) if bounds[j + 1] > bounds[j]]
    lo = np.array([np.percentile(y[bounds[j]:bounds[j + 1]], percentiles[0]) for j in keep])
    hi = np.array([np.percentile(y[bounds[j]:bounds[j + 1]], percentiles[1]) for j in keep])
    centres = np.array([0.5 * (edges[j] + edges[j + 1]) for j in keep])
    return centres, lo, hi


def _positive(v, floor=1e-300):
    """Values for a log axis: zeros and negatives become NaN (gaps), not -inf."""
    v = np.asarray(v, dtype=float).copy()
    v[~(v > floor)] = np.nan
    return v


def _sphere(ax3, centre, radius, color="tab:red"):
    u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
    ax3.plot_wireframe(centre[0] + radius * np.cos(u) * np.sin(w),
                       centre[1] + radius * np.sin(u) * np.sin(w),
                       centre[2] + radius * np.cos(w), color=color, lw=0.4, alpha=0.6,
                       gid="stop-radius")


def _equal_3d(ax3, points):
    """Equal scales on the three axes, limits from the points (N x 3, NED)."""
    lo, hi = np.nanmin(points, axis=0), np.nanmax(points, axis=0)
    centre, half = (lo + hi) / 2, max(np.max(hi - lo) / 2, 1e-6) * 1.05
    ax3.set_xlim(centre[0] - half, centre[0] + half)
    ax3.set_ylim(centre[1] - half, centre[1] + half)
    ax3.set_zlim(centre[2] + half, centre[2] - half)  # depth downward
    ax3.set_aspect("equal")


def _horizontal_distance(p, target):
    return np.hypot(p[:, 0] - target[0], p[:, 1] - target[1])


def position_views(paths, targets, stop_radius, title, colors=None, labels=None,
                   current_ned=None, believed_target=None, legend_title="status"):
    """The 3-D path with a top (north-east) view, a side view (horizontal distance to the
    target against depth) and the final approach around the target, all with equal axes.

    ``paths``: list of N x 3 NED positions; ``targets``: one NED target per path (or one for
    all); ``stop_radius`` (m) is drawn as a sphere in 3-D and as its exact outline in the
    other views (a circle in the top view, a half circle in the side view).
    ``believed_target``: where the vehicle believed the transponder was at the end (NED),
    marked in the final approach."""
    targets = np.asarray(targets, dtype=float).reshape(-1, 3)
    if len(targets) == 1:
        targets = np.repeat(targets, len(paths), axis=0)
    colors = colors or ["tab:blue"] * len(paths)
    labels = labels or [None] * len(paths)
    fig = plt.figure(figsize=(13, 10))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    top = fig.add_subplot(2, 2, 2)
    side = fig.add_subplot(2, 2, 3)
    zoom = fig.add_subplot(2, 2, 4)
    seen = set()
    for p, tg, c, lab in zip(paths, targets, colors, labels):
        lab = None if lab in seen else lab
        seen.add(lab)
        h = _horizontal_distance(p, tg)
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.2, color=c, alpha=0.8)
        top.plot(p[:, 1], p[:, 0], lw=1.2, color=c, alpha=0.8, label=lab)
        side.plot(h, p[:, 2], lw=1.2, color=c, alpha=0.8)
        zoom.plot(h, p[:, 2] - tg[2], lw=1.2, color=c, alpha=0.8)
        zoom.plot([h[-1]], [p[-1, 2] - tg[2]], "o", ms=4, color=c)
    starts = np.array([p[0] for p in paths])
    ends = np.array([p[-1] for p in paths])
    kw_start = dict(color="tab:green", s=30, zorder=5, gid="start")
    kw_target = dict(color="tab:red", marker="*", s=140, zorder=6, gid="target")
    ax3.scatter(starts[:, 0], starts[:, 1], starts[:, 2], **kw_start, label="start")
    ax3.scatter(ends[:, 0], ends[:, 1], ends[:, 2], color="black", marker="x", s=25,
                label="end")
    uniq = np.unique(targets, axis=0)
    ax3.scatter(uniq[:, 0], uniq[:, 1], uniq[:, 2], **kw_target, label="transponder")
    top.scatter(starts[:, 1], starts[:, 0], **kw_start, label="start")
    top.scatter(uniq[:, 1], uniq[:, 0], **kw_target, label="transponder")
    side.scatter(_horizontal_distance(starts, targets.T), starts[:, 2], **kw_start)
    side.scatter(np.zeros(len(uniq)), uniq[:, 2], **kw_target)
    zoom.scatter([0], [0], **kw_target)
    if believed_target is not None:
        b = np.asarray(believed_target, float) - targets[0]
        zoom.scatter([np.hypot(b[0], b[1])], [b[2]], marker="*", s=140, facecolors="none",
                     edgecolors="tab:red", zorder=6, gid="believed-target",
                     label="transponder as last believed")
    a = np.linspace(-np.pi / 2, np.pi / 2, 181)  # the sphere in (horizontal, depth): exact
    for tg in uniq:
        _sphere(ax3, tg, stop_radius)
        top.add_patch(Circle((tg[1], tg[0]), stop_radius, fill=False, color="tab:red", lw=1.0,
                             gid="stop-radius"))
        side.plot(stop_radius * np.cos(a), tg[2] + stop_radius * np.sin(a), color="tab:red",
                  lw=1.0, gid="stop-radius")
    zoom.plot(stop_radius * np.cos(a), stop_radius * np.sin(a), color="tab:red", lw=1.2,
              gid="stop-radius", label=f"stop radius {stop_radius:.3g} m")
    allp = np.vstack(list(paths) + [uniq])
    _equal_3d(ax3, allp)
    ax3.set_xlabel("x north (m)")
    ax3.set_ylabel("y east (m)")
    ax3.set_zlabel("z down (m)")
    ax3.legend(loc="upper left", fontsize=8)
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.set_title("top view (north up)", fontsize=10)
    side.set_xlabel("horizontal distance to the transponder (m)")
    side.set_ylabel("depth (m)")
    side.invert_yaxis()
    side.set_title("side view", fontsize=10)
    end_range = np.linalg.norm(ends - targets, axis=1)
    half = max(5.0 * stop_radius, 1.15 * float(np.percentile(end_range, 90)))
    zoom.set_xlim(-0.5 * stop_radius, 2 * half - 0.5 * stop_radius)
    zoom.set_ylim(half, -half)  # depth downward
    zoom.set_xlabel("horizontal distance to the transponder (m)")
    zoom.set_ylabel("depth relative to the transponder (m, down)")
    zoom.set_title("final approach (side view: true distance to the transponder)",
                   fontsize=10)
    zoom.legend(loc="upper right", fontsize=8)
    for a in (top, side, zoom):
        a.set_aspect("equal", adjustable="datalim" if a is not zoom else "box")
        a.grid(alpha=0.3)
    if labels[0] is not None:
        handles = [plt.Line2D([], [], color=c, label=f"{s} ({labels.count(s)})")
                   for s, c in dict(zip(labels, colors)).items()]
        top.legend(handles=handles, fontsize=8, loc="lower right", title=legend_title,
                   title_fontsize=8)
    if current_ned is not None and np.hypot(current_ned[0], current_ned[1]) > 0:
        speed = np.hypot(current_ned[0], current_ned[1])
        top.annotate("", xy=(0.12 + 0.08 * current_ned[1] / speed, 0.88 + 0.08 * current_ned[0]
                             / speed), xytext=(0.12, 0.88), xycoords="axes fraction",
                     arrowprops=dict(arrowstyle="->", color="tab:cyan", lw=2))
        top.text(0.12, 0.76, f"current {speed:.2g} m/s", transform=top.transAxes,
                 ha="center", fontsize=8, color="tab:cyan")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------- one run

def trajectory_figure(traj, target=None, stop_radius=None):
    """The path in NED (Figs. 4, 6, 9): 3-D, top and side views, the final approach; start,
    end and transponder marked, the stop radius drawn."""
    target = traj.target_ned if target is None else target
    stop_radius = traj.stop_radius_m if stop_radius is None else stop_radius
    p = traj.columns("x", "y", "z")
    vc = [column(traj, c) for c in ("vc_n", "vc_e", "vc_d")]
    current = None if vc[0] is None else np.array([v.mean() for v in vc])
    status = getattr(traj, "status_name", None) or traj.message
    true_final = float(np.linalg.norm(np.asarray(target) - p[-1]))
    title = (f"{traj.scenario}: trajectory ({status}: true final range {true_final:.3g} m, "
             f"stop radius {stop_radius:.3g} m, t = {traj['t'][-1]:.1f} s)")
    believed = None
    e = [column(traj, c) for c in ("e_x", "e_y", "e_z")]
    if e[0] is not None:  # the body-frame target position the law used last, rotated to NED
        from ..rotations import quat_to_rotmat

        q = traj.columns("qw", "qx", "qy", "qz")[-1]
        believed = p[-1] + quat_to_rotmat(q) @ np.array([v[-1] for v in e])
    return position_views([p], [target], stop_radius, title, current_ned=current,
                          believed_target=believed)


def _saturation_times(traj):
    """Each channel's time at its limit as the run measured it (summary.json's
    ``saturation_time_s``), or {} for a log without the run's metrics."""
    try:
        return dict(traj.summary()["saturation_time_s"])
    except (AttributeError, KeyError, TypeError, IndexError):
        return {}


def states_figure(traj, input_limits=None):
    """Velocities, attitude, range, one input per panel (Figs. 5, 7, 10) and the error
    variables z1..z4 and V2 of Section IV. ``input_limits``: [max_force_N, max_torque_Nm x3]
    to draw as saturation limits (default: the run's own when saturation was on)."""
    if input_limits is None:
        input_limits = getattr(traj, "input_limits", None)
    t = traj["t"]
    fig, axes = plt.subplots(4, 4, figsize=(17, 12), sharex=True)
    # row 0: water-relative velocities and range
    for a, (name, label) in zip(axes[0, :3], (("ur", "$u_r$"), ("vr", "$v_r$"),
                                               ("wr", "$w_r$"))):
        _limited_axis(a, t, traj[name])
        a.set_ylabel(f"{label} (m/s)")
    a = axes[0, 3]
    a.plot(t, _positive(traj["rho"]), lw=1.0, label=r"believed $\rho$ (USBL)")
    true_range = column(traj, "true_range")
    if true_range is None:
        true_range = np.linalg.norm(traj.columns("x", "y", "z") - np.asarray(traj.target_ned),
                                    axis=1)
    a.plot(t, _positive(true_range), lw=1.0, ls="--", label="true range")
    a.axhline(traj.stop_radius_m, color="tab:red", ls=":", lw=1.0, gid="stop-radius",
              label=f"stop radius {traj.stop_radius_m:.3g} m")
    a.set_yscale("log")
    a.set_ylabel("range (m, log)")
    a.legend(fontsize=7)
    # row 1: attitude and angular velocities
    a = axes[1, 0]
    for name, label in (("roll", "roll"), ("pitch", "pitch"), ("yaw", "yaw")):
        a.plot(t, np.rad2deg(np.unwrap(traj[name])), lw=1.0, label=label)
    a.set_ylabel("attitude (deg, yaw unwrapped)")
    a.legend(fontsize=7)
    for a, name in zip(axes[1, 1:], ("p", "q", "r")):
        _limited_axis(a, t, np.rad2deg(traj[name]))
        a.set_ylabel(f"{name} (deg/s)")
    # row 2: one input per panel, with its saturation limit
    at_limit = _saturation_times(traj)
    for k, (a, (name, label, unit)) in enumerate(zip(axes[2], INPUTS)):
        limit = None if input_limits is None else float(np.asarray(input_limits)[k])
        _limited_axis(a, t, traj[name], limit=limit, color="tab:green",
                      at_limit_s=at_limit.get(name))
        a.set_ylabel(f"{label} ({unit})")
    # row 3: the error variables of eqs. (8), (9), (12) and V2
    _limited_axis(axes[3, 0], t, traj["z1"])
    axes[3, 0].set_ylabel("$z_1 = u_r - V_d$ (m/s)")
    _robust_multi(axes[3, 1], t, [(traj["z2"], "$z_2$"), (traj["z3_x"], "$z_{3x}$"),
                                  (traj["z3_y"], "$z_{3y}$"), (traj["z3_z"], "$z_{3z}$")])
    axes[3, 1].set_ylabel("$z_2$, $z_3$ (quaternion error)")
    above = dict(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False,
                 borderaxespad=0.1)  # over the panel, not over its data
    axes[3, 1].legend(ncol=4, **above)
    _robust_multi(axes[3, 2], t, [(traj[f"z4_{c}"], f"$z_{{4{c}}}$") for c in "xyz"])
    axes[3, 2].set_ylabel(r"$z_4 = \omega - \omega_d$ (rad/s)")
    axes[3, 2].legend(ncol=3, **above)
    axes[3, 3].plot(t, _positive(traj["V2"]), lw=1.0)
    axes[3, 3].set_yscale("log")
    axes[3, 3].set_ylabel("$V_2$ (log)")
    for a in axes[3]:
        a.set_xlabel("t (s)")
    for a in axes.flat:
        a.grid(alpha=0.3)
    sat = "saturation limits dashed red" if input_limits is not None else "no saturation"
    fig.suptitle(f"{traj.scenario}: velocities, attitude, range, inputs ({sat}) and errors; "
                 "grey triangles: samples beyond the axis\nblack: "
                 f"{TREND_S:.0f} s running mean of a noisy signal; shaded (dense inputs): the "
                 f"5-95 % (light) and 25-75 % (dark) range of each {TREND_S:.0f} s window")
    fig.tight_layout()
    return fig


def observer_figure(traj):
    """|ẽ| and |ṽ_c| of the observer (25) on log axes (Fig. 8): the first minute, where
    Theorem 2's transient lives, and the whole run. ṽ_c = v_c - v̂_c with v̂_c the current the
    law used (after the estimate guard)."""
    t = traj["t"]
    e_err = np.linalg.norm(traj.columns("etil_n", "etil_e", "etil_d"), axis=1)
    vc_err = np.linalg.norm(traj.columns("vc_n", "vc_e", "vc_d")
                            - traj.columns("vc_hat_n", "vc_hat_e", "vc_hat_d"), axis=1)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), gridspec_kw={"width_ratios": [1, 1.6]})
    zoom = t <= t[0] + ZOOM_S
    for row, (y, label) in enumerate(((e_err, r"$|\tilde e|$ (m)"),
                                      (vc_err, r"$|\tilde v_c|$ (m/s)"))):
        for col, mask in enumerate((zoom, slice(None))):
            a = axes[row, col]
            a.plot(t[mask], _positive(y[mask]), lw=1.0, color="tab:purple")
            mean = running_mean(t[mask], y[mask], TREND_S if col else TREND_S / 5)
            if mean is not None and np.std(y[mask] - mean) > 0.2 * np.mean(y[mask]):
                a.plot(t[mask], _positive(mean), lw=1.2, color="black",
                       label=f"{TREND_S if col else TREND_S / 5:.0f} s mean")
                a.legend(fontsize=8, loc="upper right")
            a.set_yscale("log")
            a.set_ylabel(label + ", log")
            a.grid(alpha=0.3, which="both")
        axes[row, 1].axvspan(t[0], t[0] + ZOOM_S, color="tab:gray", alpha=0.12, lw=0,
                             label=f"first {ZOOM_S:.0f} s (left)")
    axes[0, 0].set_title(f"first {ZOOM_S:.0f} s", fontsize=10)
    axes[0, 1].set_title("whole run", fontsize=10)
    axes[0, 1].legend(fontsize=8)
    for a in axes[1]:
        a.set_xlabel("t (s)")
    fig.suptitle(f"{traj.scenario}: observer errors (position and current, NED norms)")
    fig.tight_layout()
    return fig


def run_figures(traj):
    figs = {"trajectory": trajectory_figure(traj), "states": states_figure(traj)}
    if traj.current_mode == "observer":
        figs["observer"] = observer_figure(traj)
    return figs


# ---------------------------------------------------------------- campaigns

def _status_legend(ax, statuses, **kw):
    handles = [plt.Line2D([], [], ls="none", marker=STATUS_STYLE.get(s, ("k", "o"))[1],
                          color=STATUS_STYLE.get(s, ("k", "o"))[0], label=s) for s in statuses]
    ax.legend(handles=handles, fontsize=8, **kw)


def _hist(ax, values, color="tab:blue", log=None):
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        ax.text(0.5, 0.5, "no runs", transform=ax.transAxes, ha="center")
        return v
    bins = min(40, max(5, v.size // 5))
    if log is None:
        log = v.min() > 0 and v.max() / v.min() > 50
    if log and v.min() > 0:
        ax.hist(v, bins=np.geomspace(v.min(), v.max() * 1.0001, bins + 1), color=color,
                alpha=0.8)
        ax.set_xscale("log")
    else:
        ax.hist(v, bins=bins, color=color, alpha=0.8)
    return v


def _run_time(row):
    """When a run reached the stop radius (arrived), or else when it ended."""
    t = row.get("time_to_reach_s") if run_status(row) == "arrived" else None
    return t if t is not None else row.get("t_final")


def _status_hist(ax, rows):
    """One stacked histogram of the runs' times, a colour per status, every status counted in
    the legend (a status no run ended in is left out)."""
    statuses = [run_status(r) for r in rows]
    names = [s for s in STATUS_STYLE if s in statuses] + sorted(set(statuses) - set(STATUS_STYLE))
    data = [np.asarray([t for r, st in zip(rows, statuses) if st == s
                        for t in [_run_time(r)] if t is not None and np.isfinite(t)], float)
            for s in names]
    if not any(d.size for d in data):
        ax.text(0.5, 0.5, "no runs", transform=ax.transAxes, ha="center")
        return
    allv = np.concatenate(data)
    bins = np.linspace(allv.min(), allv.max() + 1e-9 * max(1.0, abs(allv.max())),
                       min(40, max(5, allv.size // 5)) + 1)
    ax.hist(data, bins=bins, stacked=True, alpha=0.85, gid="status-hist",
            color=[STATUS_STYLE.get(s, ("black",))[0] for s in names],
            label=[f"{s} ({statuses.count(s)})" for s in names])
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False,
              ncol=2, borderaxespad=0.1)


def campaign_trajectories_figure(result, scenario=None):
    """The sampled runs' paths overlaid (3-D, top, side, final approach), coloured by status."""
    scenario = scenario if scenario is not None else getattr(result, "scenario", None)
    by_run = {r["run"]: r for r in result.rows}
    paths, targets, colors, labels = [], [], [], []
    default_target = None if scenario is None else scenario.target_ned
    for k, pos in sorted(result.positions.items()):
        row = by_run.get(k, {})
        target = _vector(row, "target_position_ned_m", default_target)
        if target is None:
            continue
        status = run_status(row)
        paths.append(np.asarray(pos)[:, 1:4])
        targets.append(target)
        colors.append(STATUS_STYLE.get(status, ("black", "o"))[0])
        labels.append(status)
    if not paths:
        return None
    radii = [r["stop_radius_m"] for r in result.rows if r.get("stop_radius_m")]
    radius = float(radii[0] if radii else scenario.stop_radius if scenario is not None
                   else 0.0)
    name = (result.aggregates or {}).get("scenario", "")
    total = (result.aggregates or {}).get("runs_done", len(result.rows))
    return position_views(paths, targets, radius, f"{name}: {len(paths)} of {total} runs "
                          f"shown (colour: status; the legend counts the runs shown), stop "
                          f"radius {radius:.3g} m", colors=colors, labels=labels,
                          legend_title=f"status ({len(paths)} of {total} runs shown)")


def campaign_metrics_figure(result):
    """Histograms: time to reach, final true range (with the stop radius), path length,
    status counts, and the control effort of each channel in its own unit."""
    rows = result.rows
    fig, axes = plt.subplots(2, 4, figsize=(17, 8))
    _status_hist(axes[0, 0], rows)
    axes[0, 0].set_xlabel("time (s): to reach when arrived, else when the run ended")
    _hist(axes[0, 1], [r.get("final_true_range_m") for r in rows], color="tab:orange")
    for radius in sorted({r["stop_radius_m"] for r in rows if r.get("stop_radius_m")}):
        axes[0, 1].axvline(radius, color="tab:red", ls="--", lw=1.2, gid="stop-radius",
                           label=f"stop radius {radius:.3g} m")
    axes[0, 1].legend(fontsize=8)
    axes[0, 1].set_xlabel("final true range (m)")
    _hist(axes[0, 2], [r.get("path_length_m") for r in rows], color="tab:gray")
    axes[0, 2].set_xlabel("path length (m)")
    statuses = [run_status(r) for r in rows]
    names = [s for s in STATUS_STYLE if s in statuses] + sorted(
        set(statuses) - set(STATUS_STYLE))
    counts = [statuses.count(s) for s in names]
    bars = axes[0, 3].bar(names, counts, color=[STATUS_STYLE.get(s, ("k",))[0] for s in names])
    axes[0, 3].bar_label(bars)
    axes[0, 3].set_xlabel("status")
    for a, (name, label, _) in zip(axes[1], INPUTS):
        _hist(a, [r.get(f"control_effort.{name}") for r in rows], color="tab:green")
        a.set_xlabel(rf"control effort $\int \{name}^2\,dt$ ({EFFORT_UNITS[name]})")
    for a in axes.flat:
        a.set_ylabel("runs")
        a.grid(alpha=0.3)
    agg = result.aggregates or {}
    ci = agg.get("success_rate_ci95", [0, 0])
    arrived = agg.get("arrived", agg.get("reached", 0))
    fig.suptitle(f"{agg.get('scenario', '')}: {arrived}/{agg.get('runs_done', 0)} arrived "
                 f"(95 % Wilson interval {ci[0]:.3f}-{ci[1]:.3f}; arrived = truly inside the "
                 "stop radius at the end)")
    fig.tight_layout()
    return fig


def campaign_conditions_figure(result, scenario=None):
    """Time to reach and status against the drawn start range, current speed and current
    direction relative to the path; runs that did not arrive are marked by their status."""
    scenario = scenario if scenario is not None else getattr(result, "scenario", None)
    rows = result.rows
    cond = drawn_conditions(rows, scenario)
    statuses = np.array([run_status(r) for r in rows])
    t_arrive = np.array([r["time_to_reach_s"] if r.get("time_to_reach_s") is not None
                         else r.get("t_final", np.nan) for r in rows], dtype=float)
    present = [s for s in STATUS_STYLE if s in set(statuses)] + sorted(
        set(statuses) - set(STATUS_STYLE))
    level = {s: i for i, s in enumerate(present)}
    jitter = np.random.default_rng(0).uniform(-0.15, 0.15, len(rows))
    fig, axes = plt.subplots(2, 3, figsize=(15, 8), sharex="col")
    xlabels = {"start_range_m": "start range to the transponder (m)",
               "current_speed_mps": "current speed (m/s)",
               "current_relative_direction_deg": "current direction relative to the path (deg)"
                                                 "\n0: following, ±90: across, ±180: head-on"}
    for col, key in enumerate(xlabels):
        x = cond[key]
        for s in present:
            m = statuses == s
            c, mk = STATUS_STYLE.get(s, ("black", "o"))
            # filled for arrived, hollow for the others (x and . have no inside)
            style = dict(color=c) if mk in "x." or s == "arrived" else dict(
                edgecolors=c, facecolors="none")
            axes[0, col].scatter(x[m], t_arrive[m], s=18, marker=mk, gid=f"status-{s}",
                                 **style)
            axes[1, col].scatter(x[m], level[s] + jitter[m], s=18, marker=mk, **style)
        if np.all(np.isnan(x)):
            axes[0, col].text(0.5, 0.5, "not known", transform=axes[0, col].transAxes,
                              ha="center")
        elif np.nanmax(x) - np.nanmin(x) < 1e-9:
            axes[0, col].text(0.5, 0.92, "the same in every run", transform=axes[0, col]
                              .transAxes, ha="center", fontsize=8)
        axes[1, col].set_xlabel(xlabels[key])
        if key == "current_relative_direction_deg":
            axes[1, col].set_xticks(np.arange(-180, 181, 90))
    axes[0, 0].set_ylabel("time to reach (s)\n(others: time they ended)")
    axes[1, 0].set_ylabel("status")
    for a in axes[1]:
        a.set_yticks(range(len(present)), present)
        a.set_ylim(-0.6, len(present) - 0.4)
    for a in axes.flat:
        a.grid(alpha=0.3)
    _status_legend(axes[0, 0], present, loc="best")
    name = (result.aggregates or {}).get("scenario", "")
    fig.suptitle(f"{name}: results against the drawn conditions ({len(rows)} runs)")
    fig.tight_layout()
    return fig


def campaign_figures(result, scenario=None):
    """Overlaid trajectories of the sampled runs, histograms of the metrics, and the results
    against the drawn conditions."""
    figs = {}
    if result.positions:
        fig = campaign_trajectories_figure(result, scenario)
        if fig is not None:
            figs["trajectories"] = fig
    figs["metrics"] = campaign_metrics_figure(result)
    figs["conditions"] = campaign_conditions_figure(result, scenario)
    return figs
