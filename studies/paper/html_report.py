"""A study as one self-contained HTML page: every image embedded as a base64 data URI,
no script, no external resource, so the file can be mailed or archived alone."""

from __future__ import annotations

import base64
import html
from pathlib import Path

__all__ = ["data_uri", "figure", "table", "write_page"]

_MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".svg": "image/svg+xml"}

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1250px; margin: 1.5em auto;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.6em 0; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f2f2f2; }
.claim { display: grid; grid-template-columns: minmax(16em, 1fr) 2fr; gap: 1em;
         border-top: 1px solid #ddd; padding: 0.8em 0; }
.claim img, .anim img { max-width: 100%; height: auto; display: block; margin-bottom: 0.5em; }
.holds { color: #1a7f37; font-weight: bold; } .fails { color: #c62828; font-weight: bold; }
.measured { font-family: ui-monospace, monospace; font-size: 0.85em; }
figcaption { font-size: 0.85em; color: #555; }
"""


def data_uri(path: str | Path) -> str:
    """The file at ``path`` as a ``data:`` URI (PNG, GIF, JPEG or SVG)."""
    from automaton.exceptions import ParameterError

    path = Path(path)
    mime = _MIME.get(path.suffix.lower())
    if mime is None:
        raise ParameterError(f"`path` must be an image ({', '.join(_MIME)}); got {str(path)!r}.")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def table(header: list[str], rows: list[list]) -> str:
    """An HTML table; every cell is escaped text."""
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def figure(path: Path, caption: str) -> str:
    """An embedded image with its caption."""
    alt = html.escape(caption)
    return (f'<figure><img src="{data_uri(path)}" alt="{alt}"><figcaption>{alt}</figcaption>'
            f"</figure>")


def write_page(path: str | Path, title: str, intro: str, claims: list[dict], root: Path,
               sections: list[tuple[str, str]], animation: tuple[Path, str] | None = None,
               lead: list[tuple[str, str]] = ()) -> Path:
    """Write the page.

    Parameters
    ----------
    path : the ``.html`` file to write
    title, intro : heading and first paragraph (plain text)
    claims : dicts with ``id``, ``statement``, ``measured``, ``holds`` and ``figures``
        (paths relative to ``root``); each claim is shown beside its figures
    root : folder the figure paths are relative to
    sections : (heading, HTML body) pairs after the claims, e.g. from :func:`table`
    animation : (image file, caption) shown after the introduction
    lead : (heading, HTML body) pairs before the claims (the results they derive from)
    """
    head = (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>")
    parts = [head, f"<h1>{html.escape(title)}</h1><p>{html.escape(intro)}</p>"]
    if animation is not None:
        parts.append(f"<div class='anim'>{figure(*animation)}</div>")
    for heading, body in lead:
        parts.append(f"<h2>{html.escape(heading)}</h2>{body}")
    parts.append("<h2>Claims</h2>")
    for c in claims:
        verdict = "<span class='holds'>holds</span>" if c["holds"] else \
            "<span class='fails'>does not hold</span>"
        figs = "".join(figure(root / p, f"{c['id']}: {Path(p).name}") for p in c["figures"])
        parts.append(f"<div class='claim' id='{html.escape(c['id'])}'><div>"
                     f"<b>{html.escape(c['id'])}</b> {html.escape(c['statement'])}<p>{verdict}</p>"
                     f"<p class='measured'>{html.escape(c['measured'])}</p></div>"
                     f"<div>{figs}</div></div>")
    for heading, body in sections:
        parts.append(f"<h2>{html.escape(heading)}</h2>{body}")
    parts.append("</body></html>\n")
    path = Path(path)
    path.write_text("".join(parts), encoding="utf-8")
    return path
