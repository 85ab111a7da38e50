"""report.html: one self-contained page per campaign (or comparison): the scenario and
settings, tables, the figures embedded as base64 PNG (or inline SVG), and a sortable table of
runs (a few lines of inline JavaScript). No external URLs, no matplotlib import (figures
come in as Figure objects, PNG bytes or files).

``write_report`` is the general builder; ``write_campaign_report`` fills it for a campaign.
"""

import base64
import html
import io
import json
import math
from pathlib import Path

import numpy as np

from ..core.stats import success_interval
from ..engine.runner import ROW_STATUSES as STATUSES

CHANNEL_UNITS = {"tau_u": "N²·s", "tau_p": "N²·m²·s", "tau_q": "N²·m²·s", "tau_r": "N²·m²·s"}

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:1.5em auto;
max-width:1400px;padding:0 1em;color:#1b1f24;background:#fff}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.2em;margin-top:1.6em;
border-bottom:1px solid #d0d7de;padding-bottom:.2em}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}
th,td{border:1px solid #d0d7de;padding:.2em .5em;text-align:right;white-space:nowrap}
td.text{max-width:28em;overflow:hidden;text-overflow:ellipsis}
th{background:#f3f5f7;position:sticky;top:0}td.text,th.text{text-align:left}
table.sortable th{cursor:pointer;user-select:none}
table.sortable th[aria-sort=ascending]::after{content:" \\25B2"}
table.sortable th[aria-sort=descending]::after{content:" \\25BC"}
tr:nth-child(even) td{background:#fafbfc}
pre{background:#f6f8fa;padding:.8em;overflow:auto;font-size:.8em;max-height:30em}
figure{margin:1em 0}figure img,figure svg{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.85em;color:#57606a}.runs{max-height:40em;overflow:auto}
.note{color:#57606a;font-size:.85em}
"""

# Click a header to sort by that column; again to reverse. Numbers sort by the full value in
# data-v, empty cells last, text by localeCompare.
_SORT_JS = """
(function () {
  function key(cell) {
    var v = cell.getAttribute("data-v");
    if (v !== null) { return {empty: v === "", num: true, v: parseFloat(v)}; }
    var s = cell.textContent;
    return {empty: s === "", num: false, v: s};
  }
  function compare(a, b) {
    if (a.empty || b.empty) { return a.empty === b.empty ? 0 : (a.empty ? 1 : -1); }
    if (a.num && b.num) { return a.v - b.v; }
    if (a.num !== b.num) { return a.num ? -1 : 1; }
    return a.v.localeCompare(b.v);
  }
  function sortBy(table, col, th) {
    var asc = th.getAttribute("aria-sort") !== "ascending";
    var cells = th.parentNode.cells;
    for (var i = 0; i < cells.length; i++) { cells[i].removeAttribute("aria-sort"); }
    th.setAttribute("aria-sort", asc ? "ascending" : "descending");
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    var keyed = rows.map(function (r, i) { return {r: r, k: key(r.cells[col]), i: i}; });
    keyed.sort(function (x, y) {
      var c = (x.k.empty || y.k.empty) ? compare(x.k, y.k)
                                       : (asc ? 1 : -1) * compare(x.k, y.k);
      return c !== 0 ? c : x.i - y.i;
    });
    keyed.forEach(function (o) { body.appendChild(o.r); });
  }
  var tables = document.querySelectorAll("table.sortable");
  Array.prototype.forEach.call(tables, function (table) {
    var head = table.tHead.rows[0].cells;
    Array.prototype.forEach.call(head, function (th, col) {
      th.title = "click to sort";
      th.addEventListener("click", function () { sortBy(table, col, th); });
    });
  });
})();
"""


# ---------------------------------------------------------------- general builder

def _fmt(value):
    """(text shown, data-v for sorting or None for text cells)."""
    if value is None:
        return "", ""
    if isinstance(value, (bool, np.bool_)):
        return ("true" if value else "false"), None
    if isinstance(value, (int, np.integer)):
        return str(int(value)), str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "nan", ""
        if math.isinf(v):
            return ("inf" if v > 0 else "-inf"), ("1e999" if v > 0 else "-1e999")
        return f"{v:.4g}", repr(v)  # shown to 4 digits, sorted on the full value
    return str(value), None


def _table(rows, columns=None, sortable=False, cls=""):
    """An HTML table of dict rows (columns: the union of keys in order, unless given)."""
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows for k in r))
    out = [f'<table class="{"sortable " if sortable else ""}{cls}">', "<thead><tr>"]
    first = rows[0] if rows else {}
    for c in columns:
        text_col = _fmt(first.get(c))[1] is None and first.get(c) is not None
        out.append(f'<th class="{"text" if text_col else ""}">{html.escape(str(c))}</th>')
    out.append("</tr></thead><tbody>")
    for r in rows:
        out.append("<tr>")
        for c in columns:
            shown, sort_value = _fmt(r.get(c))
            if sort_value is None:  # a long text is cut on the page, whole on hover
                out.append(f'<td class="text" title="{html.escape(shown)}">'
                           f'{html.escape(shown)}</td>')
            else:
                out.append(f'<td data-v="{html.escape(sort_value)}">{html.escape(shown)}</td>')
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _settings_html(settings):
    if settings is None:
        return ""
    if isinstance(settings, str):
        return f"<pre>{html.escape(settings)}</pre>"
    parts = []
    for name, value in settings.items():
        parts.append(f"<h3>{html.escape(str(name))}</h3>")
        if isinstance(value, str):
            parts.append("<details><summary>show the TOML</summary>"
                         f"<pre>{html.escape(value)}</pre></details>")
        elif isinstance(value, dict):
            flat = _flatten(value)
            parts.append(_table([{"setting": k, "value": _display(v)} for k, v in flat.items()],
                                ["setting", "value"]))
        else:
            parts.append(f"<p>{html.escape(_display(value))}</p>")
    return "".join(parts)


def _display(value):
    if isinstance(value, (list, tuple, np.ndarray)):
        return json.dumps(np.asarray(value).tolist())
    return _fmt(value)[0]


def _figure_html(name, fig):
    """One figure: a matplotlib Figure, PNG bytes, or a .png / .svg file."""
    caption = f"<figcaption>{html.escape(str(name))}</figcaption>"
    if hasattr(fig, "savefig"):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        data = buf.getvalue()
    elif isinstance(fig, (bytes, bytearray)):
        data = bytes(fig)
    else:
        path = Path(fig)
        if path.suffix.lower() == ".svg":
            svg = path.read_text()
            svg = svg[svg.find("<svg"):] if "<svg" in svg else svg  # drop the XML prologue
            return f'<figure id="fig-{html.escape(str(name))}">{svg}{caption}</figure>'
        data = path.read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"figures[{name!r}]: not a PNG image (give a Figure, PNG bytes or a "
                         ".png/.svg file)")
    b64 = base64.b64encode(data).decode("ascii")
    return (f'<figure id="fig-{html.escape(str(name))}"><img alt="{html.escape(str(name))}" '
            f'src="data:image/png;base64,{b64}">{caption}</figure>')


def write_report(out_dir, title, settings, tables, figures, rows, columns=None, notes=None,
                 filename="report.html"):
    """Write one self-contained HTML page and return its path.

    ``title``: the page title. ``settings``: text (shown preformatted) or a dict of sections,
    each text (e.g. a scenario's TOML) or a dict of settings (nested dicts flattened to dotted
    keys). ``tables``: dict caption -> list of row dicts. ``figures``: dict name -> matplotlib
    Figure, PNG bytes, or a .png/.svg path (embedded, never linked). ``rows``: the runs (dicts),
    shown as a table sortable by any column; ``columns`` picks and orders them (default: all
    keys). ``notes``: optional text under the title."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = list(rows or [])
    body = [f"<h1>{html.escape(title)}</h1>"]
    if notes:
        body.append(f'<p class="note">{html.escape(notes)}</p>')
    if settings:
        body.append("<h2>Scenario and settings</h2>" + _settings_html(settings))
    for caption, table_rows in (tables or {}).items():
        body.append(f"<h2>{html.escape(caption)}</h2>")
        body.append(_table(list(table_rows)) if table_rows else "<p>none</p>")
    if figures:
        body.append("<h2>Figures</h2>")
        body.extend(_figure_html(name, fig) for name, fig in figures.items())
    body.append(f"<h2>Runs ({len(rows)})</h2>")
    if rows:
        body.append('<p class="note">Click a column header to sort.</p>')
        body.append('<div class="runs">' + _table(rows, columns, sortable=True, cls="runs")
                    + "</div>")
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
            + "\n".join(body) + f"<script>{_SORT_JS}</script></body></html>\n")
    path = out / filename
    path.write_text(page, encoding="utf-8")
    return path


# ---------------------------------------------------------------- campaign analysis

def run_status(row):
    """A campaign row's status (rows from before statuses existed: arrived or not)."""
    status = row.get("status")
    if status:
        return status
    return "arrived" if row.get("reached") else "not arrived"


def _vector(row, key, default):
    cols = [f"{key}_{i}" for i in range(3)]
    if all(row.get(c) is not None for c in cols):
        return np.array([row[c] for c in cols], dtype=float)
    return None if default is None else np.asarray(default, dtype=float)


def drawn_conditions(rows, scenario=None):
    """Per run: start range (m), current speed (m/s) and the current's direction relative to
    the start-to-target path (deg, horizontal, in (-180, 180]: 0 = flowing along the path,
    ±90 = across it, ±180 = head-on), from the drawn columns (``initial_position_ned_m_*`` or
    the polar ``start_range_m`` / ``start_bearing_deg``, ``target_position_ned_m_*``,
    ``current_speed_mps``, ``current_direction_deg``) when present, else the scenario's values
    for what it does not draw. Returns a dict of arrays, NaN where neither is known."""
    drawn = set() if scenario is None else set(scenario.random)

    def fixed(key, value):  # the scenario's value, unless each run draws its own
        return None if scenario is None or key in drawn else value

    start0 = fixed("initial_position_ned_m", None if scenario is None
                   else scenario.position0_ned)
    target0 = fixed("target_position_ned_m", None if scenario is None else scenario.target_ned)
    vc0 = None if scenario is None else np.asarray(scenario.current.mean_ned, float)
    speed0 = None if vc0 is None else fixed("current_speed_mps", float(np.hypot(*vc0[:2])))
    dir0 = None if vc0 is None else fixed("current_direction_deg",
                                          float(np.rad2deg(np.arctan2(vc0[1], vc0[0]))))
    n = len(rows)
    out = {k: np.full(n, np.nan) for k in ("start_range_m", "current_speed_mps",
                                           "current_relative_direction_deg")}
    for i, row in enumerate(rows):
        speed = row.get("current_speed_mps", speed0)
        direction = row.get("current_direction_deg", dir0)
        out["current_speed_mps"][i] = np.nan if speed is None else speed
        path = None  # bearing of the path from the start to the target, deg
        if row.get("start_range_m") is not None:  # a polar start about the target
            out["start_range_m"][i] = row["start_range_m"]
            if row.get("start_bearing_deg") is not None:
                path = row["start_bearing_deg"] + 180.0  # the bearing is target -> start
        else:
            start = _vector(row, "initial_position_ned_m", start0)
            target = _vector(row, "target_position_ned_m", target0)
            if start is not None and target is not None:
                out["start_range_m"][i] = np.linalg.norm(target - start)
                path = np.rad2deg(np.arctan2(target[1] - start[1], target[0] - start[0]))
        if path is not None and direction is not None:
            rel = (direction - path) % 360.0
            out["current_relative_direction_deg"][i] = rel - 360.0 if rel > 180.0 else rel
    return out


def status_table(rows):
    """Runs per status with the fraction of the runs that ended (interrupted runs are not
    judged, as in campaign.json) and its 95 % Wilson interval."""
    statuses = [run_status(r) for r in rows]
    names = [s for s in STATUSES if s in statuses] + sorted(set(statuses) - set(STATUSES))
    n = sum(1 for s in statuses if s != "interrupted")  # as campaign.json's success rate
    out = []
    for s in names:
        k = statuses.count(s)
        if s == "interrupted" or n == 0:
            out.append({"status": s, "runs": k, "fraction": None, "95 % Wilson low": None,
                        "95 % Wilson high": None})
            continue
        lo, hi = success_interval(k, n)
        out.append({"status": s, "runs": k, "fraction": k / n, "95 % Wilson low": lo,
                    "95 % Wilson high": hi})
    return out


def percentile_table(aggregates):
    """campaign.json's percentiles, one row per metric, with units."""
    metrics = [("time_to_reach_s", "time to reach (arrived runs)", "s"),
               ("final_true_range_m", "final true range", "m"),
               ("final_range_m", "final range believed (USBL)", "m"),
               ("miss_m", "miss distance (stopped-short runs: true range - stop radius)",
                "m"),
               ("path_length_m", "path length", "m"),
               ("saturation_time_s", "time with an input saturated", "s")]
    out = []
    for key, label, unit in metrics:
        stats = aggregates.get(key)
        if stats:
            out.append({"metric": label, "unit": unit, **stats})
    for channel, stats in (aggregates.get("control_effort") or {}).items():
        if stats:
            out.append({"metric": f"control effort ∫{channel}² dt", "unit":
                        CHANNEL_UNITS.get(channel, ""), **stats})
    return out


RUN_METRICS = ("t_final", "time_to_reach_s", "final_true_range_m", "final_range_m", "miss_m",
               "path_length_m", "control_effort.tau_u", "control_effort.tau_p",
               "control_effort.tau_q", "control_effort.tau_r", "saturation_time_s.any",
               "usbl_fixes.used", "usbl_fixes.rejected", "wall_time_s", "message")


def runs_table(rows, scenario=None):
    """The runs for the sortable table: run, status, seed, what was drawn, the derived
    conditions (start range, current direction relative to the path) and the main metrics."""
    cond = drawn_conditions(rows, scenario)
    out = []
    for i, r in enumerate(rows):
        keys = list(r)
        drawn = keys[1:keys.index("seed")] if "seed" in keys and keys[:1] == ["run"] else []
        row = {"run": r.get("run"), "status": run_status(r), "seed": r.get("seed")}
        row.update({k: r[k] for k in drawn})
        row["start_range_m"] = _nan_none(cond["start_range_m"][i])
        row["current_rel_path_deg"] = _nan_none(cond["current_relative_direction_deg"][i])
        row.update({k: r[k] for k in RUN_METRICS if k in r})
        out.append(row)
    return out


def _nan_none(x):
    return None if x is None or not np.isfinite(x) else float(x)


def _toml_text(source):
    """A parsed scenario (dict) shown as TOML (for reading, not for parsing back)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in source.items() if not isinstance(v, dict)]
    for k, v in source.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines.extend(f"{kk} = {value(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


def write_campaign_report(out_dir, result, figures=None):
    """report.html of a campaign: scenario (its TOML) and campaign settings, the status table
    with Wilson intervals, the percentiles, the figures given (name -> Figure/PNG/path), and
    the sortable runs."""
    agg = result.aggregates or {}
    name = agg.get("scenario", "campaign")
    settings = {}
    source = getattr(result, "source", None)
    if source:
        settings["scenario"] = _toml_text(source)
    settings["campaign"] = {k: agg.get(k) for k in ("scenario", "seed", "runs_planned",
                                                     "runs_done", "backend", "interrupted",
                                                     "wall_time_s") if k in agg}
    lo, hi = agg.get("success_rate_ci95", [None, None])
    arrived = agg.get("arrived", agg.get("reached"))
    success = [{"runs judged": agg.get("runs_done"), "arrived": arrived,
                "success rate": agg.get("success_rate"), "95 % Wilson low": lo,
                "95 % Wilson high": hi}]
    tables = {"Success": success, "Status counts": status_table(result.rows),
              "Percentiles (p5, p25, p50, p75, p95, mean over the runs)":
                  percentile_table(agg)}
    notes = ("A run ends when the vehicle believes it is inside the stop radius (or at t_max); "
             "it counts as arrived only when its true final range is inside the stop radius "
             "(otherwise: stopped-short). Runs judged: all but interrupted ones. Intervals are "
             "95 % Wilson score intervals. Every column of every run is in campaign.csv next "
             "to this file.")
    return write_report(out_dir, f"Campaign {name}: {arrived or 0}/"
                        f"{agg.get('runs_done', 0)} arrived", settings, tables, figures or {},
                        runs_table(result.rows, getattr(result, "scenario", None)), notes=notes)
