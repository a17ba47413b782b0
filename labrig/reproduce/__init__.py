"""``labrig reproduce``: every case of the paper (Figs. 4–7) and labrig's own laws on the simulated
rig, each recorded like any slew, under each reading of the paper (labrig.reproduce.readings), and
the report made from the runs: the figures in the paper's layout, Tables 3–5, the scoreboard of the
paper's claims.

``cases`` the cases and figures · ``runner`` one case's slew and one figure's drawing, in spawned
processes · ``session`` the jobs and the pool · ``measure`` a run read back · ``paper`` the paper's
typed numbers · ``tables`` Tables 3–5 · ``claims`` the scoreboard · ``results`` results.json ·
``document``, ``markdown``, ``html`` the report · ``readings`` the readings of the paper.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["write"]


def write(results: dict[str, Any], out: Path) -> dict[str, Path]:
    """DIR/results.json (strict JSON), DIR/report.md (figures beside it) and DIR/report.html
    (self-contained), each written whole then renamed into place."""
    import os

    from labrig.formats import jsonout
    from labrig.reproduce import document, html, markdown

    blocks = document.blocks(results)
    texts = {"results.json": jsonout.dumps(results, indent=1) + "\n",
             "report.md": markdown.render(blocks),
             "report.html": html.render(blocks, out)}
    paths = {}
    for name, text in texts.items():
        path = out / name
        tmp = out / f".{name}.tmp"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
        paths[name] = path
    return paths
