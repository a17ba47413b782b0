"""The report's content as a list of blocks, made from results.json's dict, which report.md
(labrig.reproduce.markdown) and report.html (labrig.reproduce.html) each render.

Blocks: ("h1"|"h2"|"h3", text) · ("p", text with **bold** and `code`) · ("table", table dict:
columns, formats, rows, notes, title, source) · ("figure", out-relative PNG path or None, caption,
error or None).
"""

from __future__ import annotations

from typing import Any

from labrig.reproduce.cases import GROUPS

__all__ = ["Block", "blocks", "cell"]

Block = tuple[Any, ...]
VERDICT_MARK = {"holds": "holds", "does not hold": "DOES NOT HOLD", "not run": "not run"}


def cell(value: Any, fmt: str | None) -> str:
    """A table cell as text: None is '—', numbers by ``fmt``."""
    if value is None:
        return "—"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or fmt is None:
        return str(value)
    if fmt == "d":
        return str(int(value))
    text = format(value, fmt)
    # -0.00: a damping of −1e-9 % is no sign worth printing
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def _reading(results: dict, name: str) -> dict:
    return next(r for r in results["readings"] if r["name"] == name)


def _runs_table(results: dict, reading: str, group: str) -> dict:
    rows = []
    for e in results["runs"]:
        if e["reading"] != reading or e["group"] != group:
            continue
        if not e["ok"]:
            rows.append([e["case"], e["law"], *([None] * 7), f"failed: {e['error']}"])
            continue
        f = e["figures"]
        m = [x for x in e.get("identified") or [] if x.get("predicted_frequency_hz")]
        mode1 = min(m, key=lambda x: x["frequency_hz"]) if m else None
        rows.append([e["case"], e["law"], f["overshoot_deg"], f["final_error_deg"],
                     None if f["residual_rms_root_strain"] is None
                     else f["residual_rms_root_strain"] * 1e6,
                     None if f["peak_root_strain"] is None else f["peak_root_strain"] * 1e6,
                     f["peak_command_v"],
                     None if mode1 is None else mode1["frequency_hz"],
                     None if mode1 is None else mode1["damping_percent"],
                     e["exit_status"] + (f" ({', '.join(e['interlocks'])})"
                                         if e.get("interlocks") else "")])
    return {"title": "", "source": "", "columns": [
        "run", "law", "overshoot °", "final error °", "residual µε", "peak strain µε",
        "peak command V", "ERA mode 1 Hz", "%", "exit"],
        "formats": [None, None, ".2f", ".3f", ".1f", ".0f", ".1f", ".3f", ".2f", None],
        "rows": rows, "notes": []}


def _figures(results: dict, reading: str) -> list[Block]:
    out: list[Block] = []
    figs = {f["group"]: f for f in results["figures"] if f["reading"] == reading}
    for g in GROUPS:
        has_runs = any(e["reading"] == reading and e["group"] == g.name
                       for e in results["runs"])
        if not has_runs:
            continue
        f = figs.get(g.name)
        out.append(("h3", g.title))
        out.append(("p", "**What the paper's figure shows.** " + g.paper_shows
                    if g.name.startswith("fig") else g.paper_shows))
        caption = (f"{g.title}; reading {reading}. Columns: "
                   + ", ".join((f or {}).get("cases") or []))
        out.append(("figure", (f or {}).get("path"), caption,
                    (f or {}).get("error") or (None if f else "not drawn (interrupted)")))
        out.append(("table", _runs_table(results, reading, g.name)))
    return out


def _tables(results: dict, reading: str) -> list[Block]:
    t = results["by_reading"][reading]["tables"]
    return [("table", t[k]) for k in ("table3", "table4", "table5")]


def _scoreboard(results: dict) -> dict:
    names = [r["name"] for r in results["readings"]]
    shipped = results["shipped_reading"]
    first = shipped if shipped in names else names[0]
    boards = {n: results["by_reading"][n]["claims"] for n in names}
    rows = []
    for i, c in enumerate(boards[first]):
        measured = "; ".join(f"{m['run']}: {m['text']}" for m in c["measured"]) or "—"
        rows.append([f"{c['claim']} ({c['source']})", c["rule"], measured,
                     *(VERDICT_MARK[boards[n][i]["verdict"]] for n in names)])
    return {"title": f"Scoreboard (measured figures: reading {first})",
            "source": "each verdict computed from the runs by the rule beside it "
                      "(labrig.reproduce.claims)",
            "columns": ["the paper's claim", "rule", f"measured ({first})",
                        *(f"verdict: {n}" for n in names)],
            "formats": [None] * (3 + len(names)), "rows": rows, "notes": []}


def _sims(results: dict) -> dict[str, str]:
    """Each rig's simulated physics in words, from its first recorded run."""
    out: dict[str, str] = {}
    for e in results["runs"]:
        if e.get("ok") and e["rig"] not in out:
            out[e["rig"]] = e.get("sim") or "—"
    return out


def blocks(results: dict) -> list[Block]:
    names = [r["name"] for r in results["readings"]]
    shipped = results["shipped_reading"]
    first = shipped if shipped in names else names[0]
    t = results["timing"]
    n_ok = sum(1 for e in results["runs"] if e["ok"])
    out: list[Block] = [
        ("h1", "labrig reproduce: the paper's cases on the simulated rig"),
        ("p", f"`{' '.join(['labrig', 'reproduce', *t['argv']])}` — {len(results['runs'])} "
              f"runs ({n_ok} recorded and finished), "
              + ("each rig file's own sim.seed" if results['seed'] is None
                 else f"seed {results['seed']}") + f", {t['jobs']} "
              f"processes, {t['wall_s']:.1f} s. Each run is a virtual slew of the in-process "
              "simulated rig, recorded under `runs/`; the law armed on the rig file's nominal "
              "sensor constants (no calibration file is read). The simulated rigs modelled "
              + "; ".join(f"{rig}: {words}" for rig, words in _sims(results).items()) + "."
              + (" **Interrupted: the report holds the runs that finished.**"
                 if results["interrupted"] else "")),
        ("p", f"The rig files use the reading **{shipped}**: {_reading(results, shipped)['title']}"
              " (the evidence: Readings, below)."),
        ("p", "Gains: the paper's figures run Table 3's gains (`--gains paper`; Fig. 6 "
              "`--gains paper-critical`, Table 3's critically damped row; Fig. 7 adds "
              "`--torque-shaping`); labrig's own runs the rig's default law (`--gains design`) "
              "and labrig's Eq. 43 design with Table 2's weights (`--gains table2`)."),
        ("h2", "Scoreboard"),
        ("table", _scoreboard(results)),
        ("h2", f"Figures (reading {first})"),
        *_figures(results, first),
        ("h2", f"Tables 3–5 (reading {first})"),
        *_tables(results, first),
        ("h2", "Readings of the paper"),
    ]
    for r in results["readings"]:
        tag = " — used by the rig files" if r["shipped"] else ""
        out.append(("h3", f"{r['name']}: {r['title']}{tag}"))
        sets = ", ".join(f"`{k}` = {v:g}" for k, v in r["overrides"].items()) or "nothing"
        out.append(("p", f"Sets {sets}."))
        for para in (r["evidence"] or "").split("\n\n"):
            if para.strip():
                out.append(("p", " ".join(para.split())))
        if r["name"] != first:
            out.append(("p", f"The paper's figures and Tables 3–5 under {r['name']}:"))
            out.extend(_figures(results, r["name"]))
            out.extend(_tables(results, r["name"]))
    failed = [e for e in results["runs"] if not e["ok"]]
    if failed:
        out.append(("h2", "Failed runs"))
        out.append(("table", {"title": "", "source": "", "columns": ["reading", "run", "error"],
                              "formats": [None] * 3, "notes": [],
                              "rows": [[e["reading"], e["case"], e["error"]] for e in failed]}))
    out.append(("h2", "Runs"))
    out.append(("table", {
        "title": "", "source": "every run's recording, relative to this report",
        "columns": ["reading", "run", "rig", "target °", "t_f s", "gains", "feedback",
                    "recording", "exit", "wall s"],
        "formats": [None, None, None, ".0f", ".1f", None, None, None, None, ".2f"], "notes": [],
        "rows": [[e["reading"], e["case"], e["rig"], e["target_deg"], e["slew_time_s"],
                  e["gains"] + (" + time-varying" if e["time_varying"] else "")
                  + (" + torque shaping" if e["torque_shaping"] else ""), e["feedback"],
                  e["run_dir"], e["exit_status"] or "failed",
                  (t["cases"].get(f"{e['reading']}_{e['case']}") or {}).get("wall_s")]
                 for e in results["runs"]]}))
    return out
