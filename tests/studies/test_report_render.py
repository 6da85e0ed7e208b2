"""The one report renderer (studies/report_render.py): each block in Markdown and in the
self-contained HTML page, text escaped, **bold** and `code` as markup, images embedded."""

from __future__ import annotations

import base64
import re

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.report_render import (
    Bullets,
    Code,
    Figure,
    Heading,
    Only,
    Panel,
    Para,
    Table,
    data_uri,
    html,
    markdown,
    provenance_blocks,
)

PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8Dw"
                       "HwAFBQIAX8jx0gAAAABJRU5ErkJggg==")


def _blocks():
    return [Heading("Title <1>", 1), Para("a **b** `c` & d", cls="measured"),
            Table(["x | y", "z"], [[1, "<two>"], [3.5, "**4**"]]), Bullets(["i", "ii"]),
            Code("a < b\n  c"), Figure("figures/one.png", "one's figure", PNG),
            Panel([Para("**C1** left")], [Figure("figures/two.png", "C1: two", PNG)], id="C1"),
            Only("md", [Para("markdown only")]), Only("html", [Para("page only")])]


def test_markdown_of_every_block():
    md = markdown(_blocks()).splitlines()
    assert md[:4] == ["# Title <1>", "", "a **b** `c` & d", ""]
    assert md[4:9] == ["| x / y | z |", "|---|---|", "| 1 | <two> |", "| 3.5 | **4** |", ""]
    assert md[9:12] == ["- i", "- ii", ""]
    assert md[12:17] == ["```", "a < b", "  c", "```", ""]
    assert "![one's figure](figures/one.png)" in md and "![C1: two](figures/two.png)" in md
    assert md.index("**C1** left") < md.index("![C1: two](figures/two.png)")
    assert "markdown only" in md and "page only" not in md


def test_html_page_is_self_contained_escaped_and_keeps_the_markup():
    page = html(_blocks(), "T & <x>")
    assert "<title>T &amp; &lt;x&gt;</title>" in page and "<h1>Title &lt;1&gt;</h1>" in page
    assert '<p class="measured">a <b>b</b> <code>c</code> &amp; d</p>' in page
    assert ("<tr><th>x | y</th><th>z</th></tr></thead><tbody><tr><td>1</td><td>&lt;two&gt;</td>"
            "</tr><tr><td>3.5</td><td><b>4</b></td></tr></tbody>") in page
    assert "<pre>a &lt; b\n  c</pre>" in page and "<ul><li>i</li><li>ii</li></ul>" in page
    srcs = re.findall(r'<img src="([^"]*)"', page)
    assert srcs == [data_uri("x.png", PNG)] * 2 and not re.search(r'(src|href)="(?!data:)', page)
    assert base64.b64decode(srcs[0].split(",", 1)[1]) == PNG
    panel = re.search(r"<div class='claim' id='C1'><div>(.*?)</div><div>(.*?)</div></div>", page)
    assert panel and "<b>C1</b> left" in panel.group(1) and "<img " in panel.group(2)
    assert "page only" in page and "markdown only" not in page and "<script" not in page


def test_figures_are_read_from_the_root(tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "f.png").write_bytes(PNG)
    page = html([Figure("figures/f.png", "f")], "t", root=tmp_path)
    assert data_uri(tmp_path / "figures" / "f.png") in page


def test_bad_blocks_and_images_are_refused():
    with pytest.raises(ParameterError, match=r"a report block must be one of Bullets, .*; "
                                             r"got tuple"):
        html([("p", "old style")], "t")
    with pytest.raises(ParameterError, match=r"a report block must be one of .*; got str"):
        markdown([Panel(["text"], [])])
    with pytest.raises(ParameterError, match=r"`path` must be an image .*; got 'a.txt'"):
        data_uri("a.txt", b"")


def test_provenance_block():
    blocks = provenance_blocks({"hycosim": "1.0", "command": "hycosim study paper",
                                "date": "2026-12-24", "python": "3.12", "platform": None},
                               extra=["--set: none"])
    assert markdown(blocks).splitlines() == [
        "## Provenance", "", "- hycosim: 1.0", "- command: hycosim study paper",
        "- date (UTC): 2026-12-24", "- Python: 3.12", "- platform: -", "- --set: none"]
