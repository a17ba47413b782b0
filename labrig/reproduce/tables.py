"""Tables 3–5 of the paper beside labrig's, made from one reading's runs.

* Table 3, the gains: the paper's (labrig.reproduce.paper), and the gains each of labrig's laws
  ran with (a run's meta.json ``gains.g``, its all-strain case: nothing masked).
* Table 4 (steel beam) and Table 5 (solar panel), the closed-loop modes with angle feedback and
  with all strains: the paper's analysis and experiment; labrig's design model closed with the
  paper's gains and with labrig's default law (the run's own prediction:
  labrig.analysis.run_modes.predicted_modes with the gains that ran); and the modes ERA
  identified in each simulated run's free decay after t_f (its meta.json ``summary.modes``),
  each on the row of the predicted mode the loop matched it to. Predicted modes are put on the
  paper's rows by frequency (labrig.control.modes.nearest_unique, within a factor 1.5).

A table is a dict: title, source, columns, formats (one per column: a format spec for numbers),
rows (numbers, text or None for "not run / not found"), notes.
"""

from __future__ import annotations

from typing import Any

from labrig.control.modes import nearest_unique
from labrig.reproduce import paper

__all__ = ["MODE_TABLES", "table3", "tables"]

# Table 4 / 5: the rig, the paper's table, and the cases of each column's runs by feedback.
MODE_TABLES = {
    "table4": ("steel-beam", paper.TABLE4, "Table 4: steel beam, closed-loop modes",
               {"angle": ("fig4-angle", "steel-design-angle"),
                "all": ("fig4-all", "steel-design-all")}),
    "table5": ("solar-panel", paper.TABLE5, "Table 5: solar panel, closed-loop modes",
               {"angle": ("fig5-angle", "panel-design-angle"),
                "all": ("fig5-all", "panel-design-all")}),
}
MATCH_RATIO = 1.5
FEEDBACK_WORDS = {"angle": "angle", "all": "angle & strains"}


def _by_case(entries: list[dict]) -> dict[str, dict]:
    return {e["case"]: e for e in entries if e.get("ok")}


def table3(entries: list[dict]) -> dict[str, Any]:
    """The gains: Table 3's rows, then each of labrig's laws that ran with all strains."""
    rows: list[list[Any]] = []
    for rig, g in paper.TABLE3.items():
        rows.append([rig, "paper, Table 3", *g, None, None, None, None])
    seen = set()
    for e in entries:
        if not e.get("ok") or e["feedback"] != "all" or e["gains"] not in ("design", "table2"):
            continue
        if e["time_varying"] or e["torque_shaping"]:
            continue
        key = (e["rig"], e["gains"])
        if key in seen:
            continue
        seen.add(key)
        g = list((e.get("gains_ran") or {}).get("g") or [])
        n = len(g) // 2
        pos, rate = g[:n], g[n:]
        what = ("labrig default law" if e["gains"] == "design"
                else "labrig Eq. 43, Table 2 weights")
        rows.append([e["rig"], f"{what} ({e['case']})", *pos[:4],
                     *([*rate[:4]] if any(rate) else [None] * 4)])
    return {"title": "Table 3: controller gains, e_a = g·e (MU per MU)",
            "source": "paper: Table 3; labrig: meta.json gains.g of the run named",
            "columns": ["rig", "gains", "g1 (angle)", "g2 (root)", "g3 (0.22 l)", "g4 (0.5 l)",
                        "rate g1", "rate g2", "rate g3", "rate g4"],
            "formats": [None, None, ".2f", ".2f", ".2f", ".2f", ".3g", ".3g", ".3g", ".3g"],
            "rows": rows, "notes": []}


def _on_rows(reference_hz: list[float], modes: list[dict]) -> list[dict | None]:
    idx = nearest_unique(reference_hz, [m["frequency_hz"] for m in modes],
                         max_ratio=MATCH_RATIO) if modes else [None] * len(reference_hz)
    return [None if i is None else modes[i] for i in idx]


def _identified_on(pred_rows: list[dict | None], entry: dict | None,
                   notes: list[str], label: str) -> list[dict | None]:
    """ERA's modes of ``entry`` on the rows of the predicted modes they were matched to."""
    if entry is None:
        return [None] * len(pred_rows)
    out: list[dict | None] = [None] * len(pred_rows)
    for m in entry.get("identified") or []:
        pf = m.get("predicted_frequency_hz")
        row = next((i for i, p in enumerate(pred_rows)
                    if p is not None and pf is not None
                    and abs(p["frequency_hz"] - pf) <= 1e-9 * max(1.0, pf)), None)
        if row is None or out[row] is not None:
            where = ("not matched to a predicted mode" if pf is None else
                     f"matched to the predicted {pf:.3f} Hz, not on the paper's rows")
            notes.append(f"{label} ({entry['case']}): ERA also identified "
                         f"{m['frequency_hz']:.3f} Hz at {m['damping_percent']:.2f} % ({where})")
        else:
            out[row] = m
    return out


def mode_table(name: str, entries: list[dict]) -> dict[str, Any]:
    rig, ptable, title, cases = MODE_TABLES[name]
    by = _by_case(entries)
    rows: list[list[Any]] = []
    notes: list[str] = []
    for fb in ("angle", "all"):
        analysis = ptable[fb]["analysis"]
        experiment = ptable[fb]["experiment"]
        ref = [f for f, _ in analysis]
        paper_case, design_case = (by.get(c) for c in cases[fb])
        cols = []
        for label, entry in (("paper gains", paper_case), ("default law", design_case)):
            modes = (entry or {}).get("predicted") or []
            pred = _on_rows(ref, modes) if entry else [None] * len(ref)
            for m in modes:
                if not any(p is m for p in pred):
                    notes.append(f"{label} ({entry['case']}): the model also predicts "
                                 f"{m['frequency_hz']:.3f} Hz at {m['damping_percent']:.2f} % "
                                 "(not on the paper's rows)")
            cols.append((pred, _identified_on(pred, entry, notes, label)))
        for i, (fa, za) in enumerate(analysis):
            fe, ze = experiment[i] if i < len(experiment) else (None, None)
            row: list[Any] = [FEEDBACK_WORDS[fb], i + 1, fa, za, fe, ze]
            for pred, ident in cols:
                for m in (pred[i], ident[i]):
                    row += ([m["frequency_hz"], m["damping_percent"]] if m else [None, None])
            rows.append(row)
        for c in cases[fb]:
            if c not in by:
                notes.append(f"{c} did not run (or failed): its columns are empty")
    paper_num, num = [".2f", ".2f"], [".3f", ".2f"]
    return {"title": title,
            "source": (f"paper: {title.split(':')[0]}; labrig: the runs "
                       f"{', '.join(c for v in cases.values() for c in v)} (predicted: the design "
                       "model closed with the gains that ran; ERA: the run's meta.json)"),
            "columns": ["feedback", "mode", "paper analysis Hz", "%", "paper experiment Hz", "%",
                        "labrig model, paper gains Hz", "%", "ERA on sim, paper gains Hz", "%",
                        "labrig model, default law Hz", "%", "ERA on sim, default law Hz", "%"],
            "formats": [None, "d", *paper_num * 2, *num * 4], "rows": rows, "notes": notes}


def tables(entries: list[dict]) -> dict[str, dict]:
    """Tables 3, 4 and 5 from one reading's entries (labrig.reproduce.measure.record)."""
    return {"table3": table3(entries), "table4": mode_table("table4", entries),
            "table5": mode_table("table5", entries)}
