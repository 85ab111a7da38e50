"""report.html: self-contained (every figure embedded, no external URL), the tables right
(scipy's Wilson interval), and a page that renders and sorts in headless Chromium."""

import base64
import html
import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from scipy.stats import binomtest

from usbl_homing.io import report
from usbl_homing.campaigns.campaign import run_campaign, write_campaign
from usbl_homing.scenario import preset_text

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def campaign_source(t_max=700.0):
    import tomllib
    return tomllib.loads(preset_text("monte-carlo").replace("t_max_s = 1500.0",
                                                            f"t_max_s = {t_max}"))


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory):
    """A written campaign of 16 runs cut at 700 s: arrived, stopped-short and timeout runs."""
    # seed 0: 1 arrived, 14 stopped short, 1 timeout (the sampled law starting from its first fix)
    res = run_campaign(campaign_source(), 16, seed=0, workers=2, progress=False, sample=8)
    assert {"arrived", "stopped-short", "timeout"} <= {r["status"] for r in res.rows}
    out = tmp_path_factory.mktemp("campaign")
    write_campaign(out, res)
    return out, res


@pytest.fixture(scope="module")
def browser():
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no Chromium found (Debian package `chromium`; .ci/run installs it)")


def run_browser(browser, tmp_path, url, *args):
    """Headless Chromium on a file URL; returns (stdout, the console messages it logged)."""
    cmd = [browser, "--headless", "--disable-gpu", "--no-sandbox", "--hide-scrollbars",
           "--no-first-run", "--disable-extensions", f"--user-data-dir={tmp_path / 'profile'}",
           "--enable-logging=stderr", "--v=0", *args, url]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    console = [ln for ln in done.stderr.splitlines() if re.search(r":CONSOLE[:(]", ln)]
    return done.stdout, console


def test_report_is_self_contained_and_embeds_every_figure(campaign_dir):
    out, res = campaign_dir
    page = (out / "report.html").read_text()
    assert not re.search(r"https?://", page)
    # every src/href is an embedded data URI
    for ref in re.findall(r'(?:src|href)="([^"]*)"', page):
        assert ref.startswith("data:image/png;base64,")
    embedded = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    pngs = sorted(out.glob("*.png"))
    assert {p.stem for p in pngs} == {"trajectories", "metrics", "conditions"}
    assert sorted(base64.b64decode(b) for b in embedded) == sorted(p.read_bytes() for p in pngs)


def test_report_tables(campaign_dir):
    out, res = campaign_dir
    page = (out / "report.html").read_text()
    rows = res.rows
    # the runs table: one row per run, the runs in order, every seed
    runs_html = page[page.index('<table class="sortable runs">'):]
    runs_html = runs_html[:runs_html.index("</table>")]
    assert runs_html.count("<tr>") == len(rows) + 1
    for r in rows:
        assert f'data-v="{r["seed"]}"' in runs_html
    # status counts with scipy's Wilson interval
    table = report.status_table(res.rows)
    n = len(res.rows)
    assert sum(t["runs"] for t in table) == n
    for t in table:
        k = sum(1 for r in res.rows if r["status"] == t["status"])
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert t["runs"] == k
        np.testing.assert_allclose([t["95 % Wilson low"], t["95 % Wilson high"]],
                                   [ref.low, ref.high], atol=1e-12)
        assert (f"<td class=\"text\" title=\"{t['status']}\">{t['status']}</td>"
                f"<td data-v=\"{k}\">") in page
    agg = json.loads((out / "campaign.json").read_text())
    assert f'data-v="{agg["success_rate_ci95"][0]!r}"' in page
    assert "[controller]" in page and "desired_speed_mps = 2.0" in page  # the scenario
    # efforts in their own units, never summed
    assert page.count("N²·m²·s") >= 3 and "N²·s" in page


def test_write_report_for_a_comparison(tmp_path):
    """The general builder as a comparison would call it: Figure objects, an SVG file."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    svg = tmp_path / "b.svg"
    fig.savefig(svg)
    path = report.write_report(tmp_path / "cmp", "compare a vs b",
                               {"laws": {"a": {"k1": 0.025}, "b": "text"}},
                               {"success": [{"law": "a", "arrived": 3}]},
                               {"fig a": fig, "fig b": svg}, [{"run": 0, "law": "a"}])
    plt.close(fig)
    page = path.read_text()
    assert path.name == "report.html"
    assert page.count("data:image/png;base64,") == 1 and page.count("<svg") == 1
    assert "a.k1" in page and "compare a vs b" in page
    with pytest.raises(ValueError, match=r"figures\['x'\]: not a PNG"):
        report.write_report(tmp_path, "t", None, {}, {"x": b"GIF89a"}, [])


def test_console_errors_are_detected(browser, tmp_path):
    """The detector used below sees a script error (a control: the check can fail)."""
    bad = tmp_path / "bad.html"
    bad.write_text("<html><body><p>x</p><script>undefinedFunction();</script></body></html>")
    _, console = run_browser(browser, tmp_path, bad.as_uri(), "--dump-dom")
    assert any("undefinedFunction" in ln for ln in console)


def test_report_renders_in_chromium(campaign_dir, browser, tmp_path):
    import matplotlib.image

    out, _ = campaign_dir
    shot = tmp_path / "shot.png"
    _, console = run_browser(browser, tmp_path, (out / "report.html").as_uri(),
                             "--window-size=1280,2400", f"--screenshot={shot}")
    assert console == []
    img = matplotlib.image.imread(shot)[..., :3]
    assert img.shape[0] >= 1000 and img.shape[1] >= 800  # the window asked for
    colours = np.unique((img.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    assert len(colours) > 100  # text, tables and figures, not a blank page
    assert img.std() > 0.05


TEST_SCRIPT = """<script>
(function () {
  var table = document.querySelector("table.sortable.runs");
  var head = Array.prototype.slice.call(table.tHead.rows[0].cells);
  function column(name) {
    var i = head.findIndex(function (th) { return th.textContent === name; });
    return Array.prototype.map.call(table.tBodies[0].rows, function (r) {
      var c = r.cells[i];
      return c.hasAttribute("data-v") ? c.getAttribute("data-v") : c.textContent;
    });
  }
  function click(name) {
    head.find(function (th) { return th.textContent === name; }).click();
  }
  var result = {};
  click("final_true_range_m"); result.asc = column("final_true_range_m");
  result.runs_asc = column("run");
  click("final_true_range_m"); result.desc = column("final_true_range_m");
  click("time_to_reach_s"); result.reach = column("time_to_reach_s");
  click("status"); result.status = column("status");
  result.errors = window.__errors;
  var pre = document.createElement("pre"); pre.id = "test-result";
  pre.textContent = JSON.stringify(result); document.body.appendChild(pre);
})();
</script>"""


def test_runs_table_sorts_in_chromium(campaign_dir, browser, tmp_path):
    out, res = campaign_dir
    page = (out / "report.html").read_text()
    catch = ("<script>window.__errors = []; window.addEventListener('error', function (e) "
             "{ window.__errors.push(String(e.message)); });</script>")
    page = page.replace("<head>", "<head>" + catch, 1).replace("</body>", TEST_SCRIPT
                                                               + "</body>", 1)
    probe = tmp_path / "probe.html"
    probe.write_text(page)
    dom, console = run_browser(browser, tmp_path, probe.as_uri(), "--dump-dom")
    assert console == []
    found = re.search(r'<pre id="test-result">(.*?)</pre>', dom, re.S)
    assert found, dom[-2000:]
    result = json.loads(html.unescape(found.group(1)))
    assert result["errors"] == []
    final = [r["final_true_range_m"] for r in res.rows]
    assert [float(v) for v in result["asc"]] == sorted(final)  # full precision kept
    assert [float(v) for v in result["desc"]] == sorted(final, reverse=True)
    by_range = [r["run"] for r in sorted(res.rows, key=lambda r: r["final_true_range_m"])]
    assert [int(v) for v in result["runs_asc"]] == by_range  # whole rows move
    # runs without a time to reach (empty cells) sort last
    reach = result["reach"]
    filled = [float(v) for v in reach if v != ""]
    assert filled == sorted(filled) and all(v == "" for v in reach[len(filled):])
    assert len(filled) == sum(1 for r in res.rows if r["time_to_reach_s"] is not None)
    status = result["status"]
    assert sorted(status) == sorted(r["status"] for r in res.rows)
    assert all(status.index(s) + status.count(s) - 1 == len(status) - 1 - status[::-1].index(s)
               for s in set(status))  # each status contiguous
