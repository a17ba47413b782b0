"""The ``labrig calibrate`` table and JSON object of a calibration file's mapping."""

from __future__ import annotations

import math
from pathlib import Path


def summary_json(doc: dict, path: Path | str | None) -> dict:
    r = doc["result"]
    a = doc.get("angle") or {}
    strain = doc.get("strain")
    return {"rig": doc["rig"], "file": None if path is None else str(path), "date": doc["date"],
            "created": doc["created"], "c_p": r["c_p"], "c_p_se": r.get("c_p_se"),
            "c_s": r["c_s"], "c_s_se": r.get("c_s_se"), "offsets_v": r["offsets_v"],
            "offsets_se_v": r.get("offsets_se_v"), "noise_v": r.get("noise_v"),
            "pot_e0_v": r.get("pot_e0_v"),
            "hysteresis_deg": math.degrees(a["hysteresis_rad"]) if a else None,
            "hysteresis_detected": a.get("hysteresis_detected") if a else None,
            "nonlinearity_percent": a.get("nonlinearity_percent") if a else None,
            "spec_diff_percent": [s["spec_diff_percent"] for s in strain] if strain else None,
            "sources": r.get("sources", {})}


def format_table(doc: dict, path: Path | str | None) -> str:
    r = doc["result"]
    src = r.get("sources", {})
    lines = [f"calibration of {doc['rig']} ({doc['backend']}), {doc['created']}" +
             (f" → {path}" if path else "")]
    lines.append(f"  {'quantity':24s} {'value':>14s} {'std err':>11s}  source")
    lines.append(f"  {'c_p [MU/rad]':24s} {r['c_p']:14.6f} {r.get('c_p_se', 0):11.2e}  "
                 f"{src.get('c_p', '')}")
    se = r.get("c_s_se") or [0.0] * len(r["c_s"])
    strain = doc.get("strain") or [None] * len(r["c_s"])
    for k, (c, s, f) in enumerate(zip(r["c_s"], se, strain)):
        extra = f"  ({f['spec_diff_percent']:+.2f}% vs spec G·e_i/4)" if f else ""
        lines.append(f"  {f'c_s[{k + 1}] [V/strain]':24s} {c:14.5f} {s:11.2e}  "
                     f"{src.get('c_s', '')}{extra}")
    ose = r.get("offsets_se_v") or [0.0] * len(r["offsets_v"])
    noise = r.get("noise_v") or [0.0] * len(r["offsets_v"])
    for k, (o, s, nz) in enumerate(zip(r["offsets_v"], ose, noise)):
        name = "pot" if k == 0 else f"gauge {k}"
        lines.append(f"  {f'offset {name} [V]':24s} {o:+14.5f} {s:11.2e}  "
                     f"{src.get('offsets_v', '')}  (noise σ {nz * 1e3:.3f} mV)")
    a = doc.get("angle")
    if a:
        flag = "DETECTED" if a["hysteresis_detected"] else "none detected"
        lines.append(f"  pot fit: max residual {math.degrees(a['max_residual_rad']):.4f}°, "
                     f"nonlinearity {a['nonlinearity_percent']:.4f}% of span, hysteresis "
                     f"{math.degrees(a['hysteresis_rad']):.4f}° ({flag})")
    return "\n".join(lines)
