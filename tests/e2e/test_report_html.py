"""The study as one page: ``report.html`` is self-contained (every image a data URI, no
external resource), shows each claim beside its figures and the noisy run's animation,
and opens in a real headless Chromium with no console message and every image decoded."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess

import pytest
from hycosim.studies.paper import plan

_PROBE = """<script>window.addEventListener('load', () => {
  const imgs = [...document.images];
  const bad = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt);
  document.body.setAttribute('data-probe', JSON.stringify({n: imgs.length, bad: bad}));
});</script>"""


def _chromium() -> str:
    exe = next((shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)),
               None)
    if exe is None:
        if os.environ.get("CI") == "true":  # .ci/run installs it: never skip there
            pytest.fail("chromium is not installed in CI (.ci/run should install it)")
        pytest.skip("chromium is not installed (apt-get install chromium); the browser "
                    "check needs it")
    return exe


def browser_check(page, tmp_path) -> tuple[dict, list[str]]:
    """Open a copy of ``page`` with a probe script in headless Chromium: returns the probe's
    result (number of images, alt texts of those not decoded) and the console messages."""
    probe = tmp_path / f"probe-{page.name}"
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", _PROBE + "</body>"),
                     encoding="utf-8")
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path / 'chromium-profile'}",
           "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000", "--dump-dom",
           probe.as_uri()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    m = re.search(r'<body[^>]*data-probe="([^"]*)"', res.stdout)
    assert m, f"the probe did not run: {res.stdout[:500]!r} {res.stderr[-1000:]!r}"
    console = [line for line in res.stderr.splitlines() if ":CONSOLE" in line]
    return json.loads(html.unescape(m.group(1))), console


def _claim_figures(c):
    """A claim's figures shown beside it (the frontiers lead the page instead)."""
    return [p for p in c["figures"] if not p.split("/")[-1].startswith("frontier")]


def _expected_images(claims) -> int:
    """The animation, one frontier per regime, the search's convergence, each claim's figures
    and the fault section's Fig. 13."""
    return 1 + len(plan.REGIMES) + 1 + sum(len(_claim_figures(c)) for c in claims) + 1


def test_report_is_self_contained_with_each_claim_beside_its_figures(study):
    out, claims = study
    page = (out / "report.html").read_text(encoding="utf-8")
    srcs = re.findall(r'<img src="([^"]*)"', page)
    assert all(s.startswith(("data:image/png;base64,", "data:image/gif;base64,")) for s in srcs)
    assert not re.search(r'(src|href)="(?!data:)', page) and "<link" not in page
    assert sum(s.startswith("data:image/gif") for s in srcs) == 1  # the animation
    assert (out / "animation.gif").is_file()
    for c in claims:
        block = re.search(rf"<div class='claim' id='{c['id']}'>(.*?)</div></div>", page, re.DOTALL)
        assert block, c["id"]
        assert block.group(1).count("<img ") == len(_claim_figures(c))
        for p in _claim_figures(c):
            assert html.escape(f"{c['id']}: {p.split('/')[-1]}") in block.group(1)
    n = len(plan.REGIMES)
    frontiers = [s for s in srcs if s.startswith("data:image/png")][:n]
    assert len(srcs) == _expected_images(claims)
    fault = page[page.index("<h2>Fault envelope under noise</h2>"):]
    assert fault.count("<img ") == 1 and "offset-free MPC down to" in fault
    # the page opens with the answer (a paragraph and the one-line claims table), then the
    # details: the frontier figures, the switching-law table, the claims in full
    answer = page[:page.index("<h2>Details</h2>")]
    assert "In our reproduction" in answer and "<img " not in answer
    for c in claims:
        row = re.search(rf"<tr><td><b>{c['id']}</b>.*?</tr>", answer, re.DOTALL)
        assert row and ("does not hold" in row.group(0)) == (not c["holds"]), c["id"]
    md = (out / "REPORT.md").read_text()
    head = md[:md.index("## Details")]
    assert head.splitlines()[2].startswith("In our reproduction") and "![" not in head
    assert head.count("\n| **C") == len(claims)  # one table row per claim
    assert page.index("<h2>Details</h2>") < page.index(frontiers[0]) < \
        page.index("<h2>Switching laws</h2>") < page.index("<h2>Claims in detail</h2>")
    # the fallback log by cause: the tube enters paper-maneuver's gust with an infeasible
    # tightened problem in its first steps
    assert "<td>maneuver_tube</td><td>infeasible tightened problem</td>" in page


def test_report_opens_in_headless_chromium_with_every_image_decoded(study, tmp_path):
    out, claims = study
    probe, console = browser_check(out / "report.html", tmp_path)
    assert console == []
    assert probe == {"n": _expected_images(claims), "bad": []}


def test_the_browser_check_catches_a_broken_image_and_a_script_error(tmp_path):
    """The check above can fail: a missing image and a console error are both reported."""
    page = tmp_path / "bad.html"
    page.write_text("<!DOCTYPE html><html><body><img src='missing.png' alt='gone'>"
                    "<script>console.error('boom'); undefinedFunction();</script></body></html>")
    probe, console = browser_check(page, tmp_path)
    assert probe == {"n": 1, "bad": ["gone"]}
    assert len(console) == 2 and "boom" in console[0] and "undefinedFunction" in console[1]
