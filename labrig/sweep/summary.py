"""A sweep's summary per law: the median, 5th and 95th percentiles of each figure of merit over
the runs that gave it (a failed run gives none), the share of runs an interlock stopped and of
runs that failed; the table on screen and the JSON object."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labrig.sweep.run import FIGURES

__all__ = ["format_summary", "summarise"]

# The table's columns: (figure, header, scale, format).
_SHOWN = (("final_error_deg", "final err °", 1.0, ".3f"),
          ("overshoot_deg", "overshoot °", 1.0, ".3f"),
          ("settling_time_s", "settling s", 1.0, ".2f"),
          ("residual_rms_root_strain", "resid µε rms", 1e6, ".1f"),
          ("peak_root_strain", "peak µε", 1e6, ".0f"),
          ("mode1_damping_percent", "mode1 ζ %", 1.0, ".2f"))


def _stats(values: list[float]) -> dict[str, Any]:
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "median": None, "p5": None, "p95": None}
    p5, med, p95 = np.percentile(a, [5, 50, 95])
    return {"n": int(a.size), "median": float(med), "p5": float(p5), "p95": float(p95)}


def summarise(rows: list[dict], laws: list[str]) -> dict[str, dict]:
    """Per law (in the sweep's order): runs, the interlock and failure rates, and each figure's
    statistics."""
    out = {}
    for law in laws:
        mine = [r for r in rows if r["law"] == law]
        n = len(mine)
        failed = sum(1 for r in mine if r["error"])
        stopped = sum(1 for r in mine if r["interlock"])
        counts: dict[str, int] = {}
        for r in mine:
            if r["interlock"]:
                counts[r["interlock"]] = counts.get(r["interlock"], 0) + 1
        out[law] = {"runs": n, "failed": failed, "interlocked": stopped,
                    "failure_rate": failed / n if n else None,
                    "interlock_rate": stopped / n if n else None,
                    "interlocks": counts,
                    "figures": {f: _stats([r[f] for r in mine]) for f in FIGURES}}
    return out


def _cell(stats: dict, scale: float, fmt: str) -> str:
    if not stats["n"]:
        return "—"
    return (f"{stats['median'] * scale:{fmt}} [{stats['p5'] * scale:{fmt}}, "
            f"{stats['p95'] * scale:{fmt}}]")


def format_summary(summary: dict[str, dict], *, total: int, done: int, out: str) -> str:
    """The screen: per law, each shown figure's median [p5, p95], the rates."""
    head = f"sweep: {done} of {total} runs in {out}"
    lines = [head, "  median [p5, p95] over the runs of each law"]
    for law, s in summary.items():
        lines.append(f"  {law}: {s['runs']} runs, interlocked {_rate(s['interlock_rate'])}, "
                     f"failed {_rate(s['failure_rate'])}"
                     + (f" ({', '.join(f'{k} {v}' for k, v in s['interlocks'].items())})"
                        if s["interlocks"] else ""))
        for key, header, scale, fmt in _SHOWN:
            lines.append(f"    {header:<14}{_cell(s['figures'][key], scale, fmt)}")
    return "\n".join(lines)


def _rate(r: float | None) -> str:
    return "—" if r is None else f"{100 * r:.0f} %"
