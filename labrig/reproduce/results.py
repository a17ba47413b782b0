"""results.json: everything the report shows, made from the runs (labrig.reproduce.measure), the
paper's typed numbers (labrig.reproduce.paper) and the readings; strict JSON
(labrig.formats.jsonout). ``timing`` holds the only figures that differ between two runs of the
same seed (the machine's time), ``out``-relative paths everything else.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from labrig.reproduce import claims, measure, tables
from labrig.reproduce.cases import GROUPS
from labrig.reproduce.session import Outcome

__all__ = ["FORMAT", "build"]

FORMAT = "labrig-reproduce/1"


def build(outcome: Outcome, readings: list[Any], shipped: str, *, seed: int | None,
          jobs: int, argv: list[str]) -> dict[str, Any]:
    out = outcome.out
    entries = []
    for job in outcome.jobs:
        res = outcome.results.get((job.reading, job.case.name))
        if res is None:
            continue                      # cancelled by Ctrl-C
        entries.append(measure.record(job, res, out))
    by_reading: dict[str, list[dict]] = {}
    for e in entries:
        by_reading.setdefault(e["reading"], []).append(e)
    figures = []
    for (reading, group), f in sorted(outcome.figures.items()):
        g = next(x for x in GROUPS if x.name == group)
        path = f.get("path")
        figures.append({"reading": reading, "group": group, "title": g.title,
                        "paper_shows": g.paper_shows,
                        "cases": [e["case"] for e in by_reading.get(reading, [])
                                  if e["group"] == group and e["ok"]],
                        "path": None if path is None else Path(path).relative_to(out).as_posix(),
                        "panels": f.get("panels") or [], "error": f.get("error")})
    per_reading = {}
    for r in readings:
        mine = by_reading.get(r.name, [])
        per_reading[r.name] = {"tables": tables.tables(mine), "claims": claims.score(mine)}
    return {
        "format": FORMAT,
        "seed": seed,
        "shipped_reading": shipped,
        "readings": [{"name": r.name, "title": r.title, "overrides": dict(r.overrides),
                      "evidence": r.evidence, "shipped": r.name == shipped} for r in readings],
        "interrupted": outcome.interrupted,
        "runs": entries,
        "figures": figures,
        "by_reading": per_reading,
        "timing": {"argv": argv, "jobs": jobs, "wall_s": outcome.wall_s,
                   "cases": {f"{k[0]}_{k[1]}": {"wall_s": v.get("wall_s"),
                                                "cpu_s": v.get("cpu_s")}
                             for k, v in sorted(outcome.results.items())},
                   "figures": {f"{k[0]}_{k[1]}": v.get("wall_s")
                               for k, v in sorted(outcome.figures.items())}},
    }
