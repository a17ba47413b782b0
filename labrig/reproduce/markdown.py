"""report.md: the report's blocks (labrig.reproduce.document) as Markdown, its figures the PNG
files beside it (``figures/``)."""

from __future__ import annotations

from labrig.reproduce.document import Block, cell

__all__ = ["render"]


def _esc(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table(t: dict) -> list[str]:
    lines = []
    if t.get("title"):
        lines += [f"**{t['title']}**", ""]
    lines.append("| " + " | ".join(_esc(c) for c in t["columns"]) + " |")
    lines.append("|" + "---|" * len(t["columns"]))
    for row in t["rows"]:
        lines.append("| " + " | ".join(_esc(cell(v, f)) for v, f in zip(row, t["formats"]))
                     + " |")
    lines.append("")
    if t.get("source"):
        lines += [f"*Source: {t['source']}.*", ""]
    for n in t.get("notes") or []:
        lines += [f"- {n}"]
    if t.get("notes"):
        lines.append("")
    return lines


def render(blocks: list[Block]) -> str:
    lines: list[str] = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            lines += ["#" * int(kind[1]) + " " + b[1], ""]
        elif kind == "p":
            lines += [b[1], ""]
        elif kind == "table":
            lines += _table(b[1])
        elif kind == "figure":
            _, path, caption, error = b
            if path is not None:
                lines += [f"![{_esc(caption)}]({path})", "", f"*{caption}*", ""]
            else:
                lines += [f"*Figure not drawn: {error}*", ""]
    return "\n".join(lines).rstrip() + "\n"
