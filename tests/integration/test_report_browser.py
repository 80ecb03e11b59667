"""The report in a real headless browser (Chromium, no Playwright: it would download its own browsers): the header
boxes do not overlap, every image decodes, the phases collapse; and a screenshot for a person to look at.

A script injected into a copy of report.html measures the page after layout and writes its findings into the DOM,
which ``chromium --headless --dump-dom`` prints. Skipped, with the reason, where no Chromium is installed
(``make browser`` installs the Debian package ``chromium`` where it can)."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess

import pytest

from twisttilt.app.experiments import run_compare

pytestmark = pytest.mark.slow

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
SCENARIO = """schema = 1
name = "browser"
description = "two set-points, so that the report has phases"
duration_s = 4.0
[slew]
position_m_s = 0.2
[[setpoints]]
t_s = 0.5
z_m = 0.1
x_m = 0.05
[[setpoints]]
t_s = 2.0
yaw_deg = 10.0
"""
PROBE = """<script>
window.addEventListener('load', function () {
  var els = Array.prototype.slice.call(document.querySelectorAll('dl.meta dt, dl.meta dd'));
  var boxes = els.map(function (e) { return e.getBoundingClientRect(); });
  var overlaps = [];
  for (var i = 0; i < boxes.length; i++) for (var j = i + 1; j < boxes.length; j++) {
    var a = boxes[i], b = boxes[j], eps = 0.5;
    if (a.left < b.right - eps && b.left < a.right - eps && a.top < b.bottom - eps && b.top < a.bottom - eps)
      overlaps.push([els[i].textContent.slice(0, 40), els[j].textContent.slice(0, 40)]);
  }
  var imgs = Array.prototype.slice.call(document.images);
  var details = Array.prototype.slice.call(document.querySelectorAll('details'));
  var empty = boxes.filter(function (r) { return r.width <= 0 || r.height <= 0; }).length;
  var out = {boxes: boxes.length, empty_boxes: empty, overlaps: overlaps,
             images: imgs.map(function (im) { return [im.getAttribute('data-file'), im.naturalWidth]; }),
             details: details.length, details_open: details.filter(function (d) { return d.open; }).length,
             page_height: document.documentElement.scrollHeight};
  var pre = document.createElement('pre');
  pre.id = 'layout-check';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"""


def _browser() -> str | None:
    return next((p for b in BROWSERS if (p := shutil.which(b))), None)


def _run(browser: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", *args],
                          capture_output=True, text=True, timeout=120)


def _layout(browser: str, page_path) -> tuple[dict, int]:
    """Return (what the probe measured on ``page_path`` after layout, the number of its header ``<dt>`` boxes)."""
    page = page_path.read_text(encoding="utf-8")
    n_meta = page[page.index('<dl class="meta">'):page.index("</dl>")].count("<dt>")
    probe = page_path.with_name("probe.html")
    probe.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    r = _run(browser, "--virtual-time-budget=5000", "--dump-dom", probe.as_uri())
    m = re.search(r'<pre id="layout-check">(.*?)</pre>', r.stdout, flags=re.S)
    assert m, f"the probe did not run: rc {r.returncode}, stderr {r.stderr[-2000:]}"
    return json.loads(html.unescape(m.group(1))), n_meta


@pytest.fixture(scope="module")
def browser():
    path = _browser()
    if path is None:
        pytest.skip(f"no Chromium found (looked for {', '.join(BROWSERS)}): run `make browser` or "
                    "`apt-get install chromium` to check the report in a browser")
    return path


def test_the_report_lays_out_in_chromium_without_overlapping_header_boxes(browser, tmp_path):
    scen = tmp_path / "browser.toml"
    scen.write_text(SCENARIO)
    outcome = run_compare(scenario=scen, seeds=2, out=tmp_path / "report", fidelity="design")
    found, n_meta = _layout(browser, outcome.html_path)
    assert found["boxes"] == 2 * n_meta and found["empty_boxes"] == 0, found
    assert found["overlaps"] == [], found["overlaps"]
    assert found["images"] and all(w > 0 for _, w in found["images"]), found["images"]
    assert {f for f, _ in found["images"]} >= {"tracking.png", "actuators-12-input.png", "actuators-6-input.png"}
    assert found["details"] == 3 and found["details_open"] == 0  # one collapsed section per phase

    shot = tmp_path / "report.png"
    r = _run(browser, "--window-size=1300,2200", f"--screenshot={shot}", outcome.html_path.as_uri())
    assert shot.is_file(), r.stderr[-2000:]
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[1] == 1300 and (img[..., :3] < 0.5).any()  # text and figures were drawn
    if keep := os.environ.get("TWISTTILT_KEEP_SCREENSHOT"):  # a path: where to copy the screenshot to look at
        shutil.copy(shot, keep)


def test_the_experiments_index_lays_out_in_chromium_without_overlapping_header_boxes(browser, tmp_path):
    """The experiments index: its header boxes do not overlap, its headline table is drawn, every report link
    resolves, and a screenshot renders."""
    from twisttilt.app.experiments import run_experiments

    scen = tmp_path / "browser.toml"
    scen.write_text(SCENARIO)
    e = run_experiments(out=tmp_path / "exp", scenarios=[scen], fidelity="design", progress=False)
    page = e.index_html.read_text(encoding="utf-8")
    assert '<dl class="meta">' in page
    found, n_meta = _layout(browser, e.index_html)
    assert found["boxes"] == 2 * n_meta and found["empty_boxes"] == 0 and found["overlaps"] == [], found
    assert all(w > 0 for _, w in found["images"]), found["images"]
    for href in re.findall(r'href="([^"#]+)"', page):
        if not href.startswith(("http:", "https:")):
            assert (e.index_html.parent / html.unescape(href)).is_file(), href
    shot = tmp_path / "index.png"
    r = _run(browser, "--window-size=1300,900", f"--screenshot={shot}", e.index_html.as_uri())
    assert shot.is_file(), r.stderr[-2000:]
