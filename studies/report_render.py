"""One renderer for hycosim's reports (the paper study, the stability report, a sweep).

A report is a list of blocks - :class:`Heading`, :class:`Para`, :class:`Table` (a header
and rows), :class:`Figure`, :class:`Code`, :class:`Bullets`, :class:`Panel` (two columns
side by side: a claim beside its figures) and :class:`Only` (blocks for one format) -
rendered by :func:`markdown` as Markdown and by :func:`html` as one self-contained HTML
page: every image a data URI, no script, no external resource, so the file can be mailed
or archived alone. The page is a Jinja2 template (autoescaped); in both formats
``**bold**`` and ```code``` in a text are markup, everything else is text.

>>> from hycosim.studies.report_render import Heading, Para, Table, markdown
>>> print(markdown([Heading("Runs", 1), Para("**2** runs"), Table(["a", "b"], [[1, 2]])]))
# Runs
<BLANKLINE>
**2** runs
<BLANKLINE>
| a | b |
|---|---|
| 1 | 2 |
<BLANKLINE>
"""

from __future__ import annotations

import base64
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

__all__ = ["Block", "Bullets", "Code", "Figure", "Heading", "Only", "Panel", "Para", "Table",
           "data_uri", "html", "markdown", "provenance_blocks"]


@dataclass(frozen=True)
class Heading:
    """A heading; ``level`` 1 is the title."""

    text: str
    level: int = 2
    kind = "heading"


@dataclass(frozen=True)
class Para:
    """A paragraph; ``cls`` a CSS class of the page (e.g. ``holds``, ``measured``)."""

    text: str
    cls: str | None = None
    kind = "para"


@dataclass(frozen=True)
class Table:
    """A table from rows: ``header`` and ``rows`` of cells (any value, shown as text)."""

    header: Sequence[Any]
    rows: Sequence[Sequence[Any]]
    kind = "table"


@dataclass(frozen=True)
class Figure:
    """An image: ``src`` is its path in Markdown (relative to the report) and, without
    ``data``, the file read (relative to the page's ``root``) to embed it in HTML."""

    src: str
    caption: str
    data: bytes | None = None
    kind = "figure"


@dataclass(frozen=True)
class Code:
    """Preformatted text."""

    text: str
    kind = "code"


@dataclass(frozen=True)
class Bullets:
    """A bulleted list."""

    items: Sequence[str]
    kind = "bullets"


@dataclass(frozen=True)
class Panel:
    """Two columns side by side in HTML (one after the other in Markdown): a claim
    beside its figures. ``id`` is the HTML element's id."""

    left: Sequence[Block]
    right: Sequence[Block]
    id: str | None = None
    cls: str = "claim"
    kind = "panel"


@dataclass(frozen=True)
class Only:
    """Blocks for one format only: ``fmt`` is ``"md"`` or ``"html"``."""

    fmt: str
    blocks: Sequence[Block] = field(default_factory=list)
    kind = "only"


Block = Union[Heading, Para, Table, Figure, Code, Bullets, Panel, Only]

_MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".svg": "image/svg+xml"}

#: The page's style (one for every report).
CSS = """
body { font-family: system-ui, sans-serif; max-width: 1250px; margin: 1.5em auto;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.6em 0; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f2f2f2; }
pre { background: #f4f4f4; padding: 6px; }
.claim { display: grid; grid-template-columns: minmax(16em, 1fr) 2fr; gap: 1em;
         border-top: 1px solid #ddd; padding: 0.8em 0; }
img { max-width: 100%; height: auto; display: block; margin-bottom: 0.5em; }
.holds { color: #1a7f37; font-weight: bold; } .fails { color: #c62828; font-weight: bold; }
.measured { font-family: ui-monospace, monospace; font-size: 0.85em; }
figcaption { font-size: 0.85em; color: #555; }
"""


# ------------------------------------------------------------------------- Markdown

def _cell(value: Any) -> str:
    return str(value).replace("|", "/").replace("\n", " ")


def _md(blocks: Sequence[Block]) -> list[str]:
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out += [f"{'#' * b.level} {b.text}", ""]
        elif isinstance(b, Para):
            out += [b.text, ""]
        elif isinstance(b, Code):
            out += ["```", b.text, "```", ""]
        elif isinstance(b, Table):
            out += ["| " + " | ".join(map(_cell, b.header)) + " |", "|---" * len(b.header) + "|",
                    *("| " + " | ".join(map(_cell, r)) + " |" for r in b.rows), ""]
        elif isinstance(b, Figure):
            out += [f"![{b.caption}]({b.src})", ""]
        elif isinstance(b, Bullets):
            out += [*(f"- {i}" for i in b.items), ""]
        elif isinstance(b, Panel):
            out += _md([*b.left, *b.right])
        elif isinstance(b, Only):
            out += _md(b.blocks) if b.fmt == "md" else []
        else:
            raise _bad(b)
    return out


def markdown(blocks: Sequence[Block]) -> str:
    """The blocks as Markdown: each block followed by a blank line."""
    return "\n".join(_md(blocks))


# ----------------------------------------------------------------------------- HTML

_PAGE = """\
<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{{ title }}</title>
<style>{{ css }}</style></head><body>
{% macro render(b) -%}
{%- if b.kind == "heading" -%}
<h{{ b.level }}>{{ b.text | inline }}</h{{ b.level }}>
{%- elif b.kind == "para" -%}
<p{% if b.cls %} class="{{ b.cls }}"{% endif %}>{{ b.text | inline }}</p>
{%- elif b.kind == "code" -%}
<pre>{{ b.text }}</pre>
{%- elif b.kind == "table" -%}
<table><thead><tr>{% for h in b.header %}<th>{{ h | inline }}</th>{% endfor %}</tr></thead>
{#- #}<tbody>{% for r in b.rows %}<tr>{% for c in r %}<td>{{ c | inline }}</td>{% endfor %}</tr>
{%- endfor %}</tbody></table>
{%- elif b.kind == "figure" -%}
<figure><img src="{{ uri(b) }}" alt="{{ b.caption }}"><figcaption>{{ b.caption }}</figcaption>
{#- #}</figure>
{%- elif b.kind == "bullets" -%}
<ul>{% for i in b.items %}<li>{{ i | inline }}</li>{% endfor %}</ul>
{%- elif b.kind == "panel" -%}
<div class='{{ b.cls }}'{% if b.id %} id='{{ b.id }}'{% endif %}><div>
{%- for x in b.left %}{{ render(x) }}{% endfor %}</div><div>
{%- for x in b.right %}{{ render(x) }}{% endfor %}</div></div>
{%- elif b.kind == "only" and b.fmt == "html" -%}
{% for x in b.blocks %}{{ render(x) }}{% endfor %}
{%- endif -%}
{%- endmacro %}
{% for b in blocks %}{{ render(b) }}
{% endfor %}</body></html>
"""


def _inline(text: Any):
    """``**bold**`` and ```code``` of a text as HTML, the rest escaped."""
    from markupsafe import Markup, escape

    s = str(escape(str(text)))
    s = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", s)
    return Markup(re.sub(r"`(.+?)`", r"<code>\1</code>", s))


def data_uri(path: str | Path, data: bytes | None = None) -> str:
    """The image at ``path`` (or its bytes ``data``) as a ``data:`` URI (PNG, GIF, JPEG or
    SVG, by the name's suffix)."""
    from hycosim.automaton.exceptions import ParameterError

    path = Path(path)
    mime = _MIME.get(path.suffix.lower())
    if mime is None:
        raise ParameterError(f"`path` must be an image ({', '.join(_MIME)}); got {str(path)!r}.")
    raw = path.read_bytes() if data is None else data
    return f"data:{mime};base64,{base64.b64encode(raw).decode('ascii')}"


def _bad(b) -> Exception:
    from hycosim.automaton.exceptions import ParameterError

    return ParameterError(f"a report block must be one of {', '.join(__all__[1:9])}; "
                          f"got {type(b).__name__}.")


def _check(blocks: Sequence[Block]) -> None:
    for b in blocks:
        if not isinstance(b, (Heading, Para, Table, Figure, Code, Bullets, Panel, Only)):
            raise _bad(b)
        if isinstance(b, Panel):
            _check([*b.left, *b.right])
        elif isinstance(b, Only):
            _check(b.blocks)


def html(blocks: Sequence[Block], title: str, root: str | Path | None = None,
         css: str = CSS) -> str:
    """The blocks as one self-contained HTML page titled ``title``; a :class:`Figure`
    without ``data`` is read from ``root / src`` and embedded."""
    import jinja2
    from markupsafe import Markup

    _check(blocks)
    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    env.filters["inline"] = _inline
    base = Path(root) if root is not None else Path.cwd()
    page = env.from_string(_PAGE)
    return page.render(title=title, css=Markup(css), blocks=list(blocks),
                       uri=lambda b: data_uri(base / b.src if b.data is None else b.src, b.data))


# ------------------------------------------------------------------------ provenance

def provenance_blocks(prov: dict, heading: str = "Provenance", extra: Sequence[str] = ()
                      ) -> list[Block]:
    """How a report was made (:func:`studies.output.provenance`: version, command, date,
    Python, platform) as a heading and a list, with ``extra`` items after them."""
    names = {"hycosim": "hycosim", "command": "command", "date": "date (UTC)",
             "python": "Python", "platform": "platform"}
    items = [f"{label}: {'-' if prov.get(k) is None else prov[k]}" for k, label in names.items()
             if k in prov]
    return [Heading(heading), Bullets([*items, *extra])]
