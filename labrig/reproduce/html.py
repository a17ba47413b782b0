"""report.html: the report's blocks (labrig.reproduce.document) as one self-contained page: the
figures inlined as base64 PNG data, the style inline, no script, no link to anything outside the
file, so it opens from disk anywhere."""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

from labrig.reproduce.document import Block, cell

__all__ = ["render"]

STYLE = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.86em; }
th, td { border: 1px solid #ccc; padding: 3px 6px; vertical-align: top; }
th { background: #f2f2f2; } td.n { text-align: right; font-variant-numeric: tabular-nums; }
caption { caption-side: top; text-align: left; font-weight: 600; padding: 4px 0; }
.src { color: #666; font-size: 0.85em; margin: -0.5em 0 1em; }
.holds { background: #e3f4e3; } .fails { background: #f9dddd; } .notrun { color: #888; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #555; font-size: 0.9em; } code { background: #f4f4f4; padding: 0 3px; }
"""


def _inline(text: str) -> str:
    """Escaped text with **bold** and `code` as tags (nothing else is markup)."""
    out = html.escape(text, quote=True)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", out)


def _td(text: str, fmt: str | None, value: object) -> str:
    cls = ""
    if text in ("holds", "DOES NOT HOLD", "not run"):
        cls = {"holds": "holds", "DOES NOT HOLD": "fails", "not run": "notrun"}[text]
    elif isinstance(value, (int, float)) and fmt is not None:
        cls = "n"
    attr = f' class="{cls}"' if cls else ""
    return f"<td{attr}>{_inline(text)}</td>"


def _table(t: dict) -> str:
    parts = ["<table>"]
    if t.get("title"):
        parts.append(f"<caption>{_inline(t['title'])}</caption>")
    parts.append("<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in t["columns"]) + "</tr>")
    for row in t["rows"]:
        parts.append("<tr>" + "".join(_td(cell(v, f), f, v) for v, f in zip(row, t["formats"]))
                     + "</tr>")
    parts.append("</table>")
    if t.get("source"):
        parts.append(f'<p class="src">Source: {_inline(t["source"])}.</p>')
    if t.get("notes"):
        parts.append("<ul>" + "".join(f"<li>{_inline(n)}</li>" for n in t["notes"]) + "</ul>")
    return "\n".join(parts)


def _figure(out: Path, path: str | None, caption: str, error: str | None) -> str:
    if path is None:
        return f"<p><em>Figure not drawn: {_inline(error or '')}</em></p>"
    data = base64.b64encode((out / path).read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption, quote=True)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{_inline(caption)}</figcaption>'
            "</figure>")


def render(blocks: list[Block], out: Path) -> str:
    """The page; ``out`` is the directory the blocks' figure paths are relative to."""
    title = next((b[1] for b in blocks if b[0] == "h1"), "labrig reproduce")
    body = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            body.append(f"<{kind}>{_inline(b[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{_inline(b[1])}</p>")
        elif kind == "table":
            body.append(_table(b[1]))
        elif kind == "figure":
            body.append(_figure(out, b[1], b[2], b[3]))
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")
