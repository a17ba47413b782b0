"""The scoreboard: each of the paper's claims, the figures measured on the simulated runs, and a
verdict computed from them by the rule stated beside it — never written by hand.

A verdict is ``holds``, ``does not hold``, or ``not run`` (a run the rule needs is missing or
failed). The figures are the runs' own (their meta.json summaries and recordings, through
labrig.reproduce.measure): the residual vibration is the summary's RMS root strain after t_f, the
overshoot its largest angle past the target, in degrees; ERA's first mode the lowest mode it
identified and matched to a predicted one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["CLAIMS", "HOLDS", "NOT_HOLD", "NOT_RUN", "score"]

HOLDS, NOT_HOLD, NOT_RUN = "holds", "does not hold", "not run"

# The rules' thresholds, named once (the rule texts print them).
STRAIN_RESIDUAL_RATIO = 0.5     # strain feedback's residual at most half the angle-only one's
SLIGHT_PERCENT = 25.0           # "reduced slightly more": by more than 0, less than 25 %
PANEL_OVERSHOOT = 0.02          # panel angle-only overshoot at least 2 % of the slew angle
STEEL_OVERSHOOT = 0.01          # steel angle-only at most 1 % of its slew angle
SQUARE_RATIO = 0.2              # third harmonic ≥ 0.2 of the fundamental (square 1/3, sine 0)
SHAPING_RATIO = 0.5             # torque shaping's residual at most half case 2's
DAMPING_FACTOR = 2.0            # identified ≥ 2 × predicted damping, and ≥ predicted + 1 point
DAMPING_POINTS = 1.0
TV_FACTOR = 2.0                 # "not significantly": neither figure better by a factor 2
SIMILAR_FACTOR = 2.0            # "similar performance": residual at most 2× the other's


def _fig(e: dict, key: str) -> float | None:
    return (e.get("figures") or {}).get(key)


def _ue(x: float | None) -> str:
    return "—" if x is None else f"{x * 1e6:.1f} µε"


def _deg(x: float | None) -> str:
    return "—" if x is None else f"{x:.2f}°"


def _pct(x: float) -> str:
    text = f"{x:.2f}"
    return (text[1:] if text == "-0.00" else text) + " %"


def _need(by: dict[str, dict], *names: str) -> list[dict] | None:
    got = [by.get(n) for n in names]
    return None if any(g is None for g in got) else got   # type: ignore[return-value]


def _result(verdict: str, measured: list[list[Any]]) -> dict[str, Any]:
    return {"verdict": verdict, "measured": measured}


def strain_residual(by: dict[str, dict], angle: str, strains: tuple[str, ...]) -> dict:
    base = by.get(angle)
    others = [by[s] for s in strains if s in by]
    if base is None or not others or _fig(base, "residual_rms_root_strain") is None:
        return _result(NOT_RUN, [])
    r0 = _fig(base, "residual_rms_root_strain")
    measured = [[angle, "residual RMS root strain", _ue(r0), r0]]
    ok = True
    for e in others:
        r = _fig(e, "residual_rms_root_strain")
        ratio = None if r is None or not r0 else r / r0
        measured.append([e["case"], "residual RMS root strain",
                         f"{_ue(r)} ({'—' if ratio is None else f'{ratio:.2f}'}× angle-only)", r])
        ok = ok and ratio is not None and ratio <= STRAIN_RESIDUAL_RATIO
    return _result(HOLDS if ok else NOT_HOLD, measured)


def peak_strain(by: dict[str, dict], fewer: str, more: str, *, slight: bool,
                also: str | None = None) -> dict:
    """``more``'s peak root strain below ``fewer``'s (by less than SLIGHT_PERCENT if ``slight``)."""
    got = _need(by, fewer, more)
    if got is None:
        return _result(NOT_RUN, [])
    p_few, p_more = (_fig(e, "peak_root_strain") for e in got)
    if p_few is None or p_more is None:
        return _result(NOT_RUN, [])
    drop = (p_few - p_more) / p_few * 100.0
    shown = [by[also]] if also in by else []
    measured = [[e["case"], "peak root strain", _ue(_fig(e, "peak_root_strain")),
                 _fig(e, "peak_root_strain")] for e in (*shown, *got)]
    measured.append([f"{more} vs {fewer}", "reduction", f"{drop:.1f} %", drop])
    ok = 0.0 < drop < SLIGHT_PERCENT if slight else drop > 0.0
    return _result(HOLDS if ok else NOT_HOLD, measured)


def _residual_pairs(by: dict[str, dict], fig: str, against: str):
    """(feedback, run, other run, their residual RMS root strains) for each feedback both
    figures ran with a residual."""
    for fb in ("angle", "all"):
        s, c = by.get(f"{fig}-{fb}"), by.get(f"{against}-{fb}")
        if s is None or c is None:
            continue
        rs, rc = _fig(s, "residual_rms_root_strain"), _fig(c, "residual_rms_root_strain")
        if rs is not None and rc is not None:
            yield fb, s, c, rs, rc


def shaping_vs_critical(by: dict[str, dict]) -> dict:
    measured, ok, pairs = [], True, 0
    for fb, s, c, rs, rc in _residual_pairs(by, "fig7", "fig6"):
        pairs += 1
        measured.append([f"fig7-{fb} (t_f {s['slew_time_s']:g} s) vs fig6-{fb} "
                         f"(t_f {c['slew_time_s']:g} s)", "residual RMS root strain",
                         f"{_ue(rs)} vs {_ue(rc)}", rs])
        ok = ok and s["slew_time_s"] < c["slew_time_s"] and rs <= SIMILAR_FACTOR * rc
    if not pairs:
        return _result(NOT_RUN, [])
    return _result(HOLDS if ok else NOT_HOLD, measured)


def panel_overshoot(by: dict[str, dict]) -> dict:
    got = _need(by, "fig5-angle", "fig4-angle")
    if got is None:
        return _result(NOT_RUN, [])
    panel, steel = got
    op, os_ = _fig(panel, "overshoot_deg"), _fig(steel, "overshoot_deg")
    if op is None or os_ is None:
        return _result(NOT_RUN, [])
    fp, fs = op / panel["target_deg"], os_ / steel["target_deg"]
    measured = [["fig5-angle", "overshoot", f"{_deg(op)} ({fp * 100:.1f} % of 30°)", op],
                ["fig4-angle", "overshoot", f"{_deg(os_)} ({fs * 100:.1f} % of 45°)", os_]]
    ok = fp >= PANEL_OVERSHOOT and fs <= STEEL_OVERSHOOT
    return _result(HOLDS if ok else NOT_HOLD, measured)


def panel_square(by: dict[str, dict]) -> dict:
    base = by.get("fig5-angle")
    if base is None:
        return _result(NOT_RUN, [])
    h0 = base.get("command_harmonic3")
    text = ("at rest" if h0 is None
            else f"{h0['ratio']:.3f} (f₀ {h0['fundamental_hz']:.2f} Hz)")
    measured = [["fig5-angle", "command's 3rd harmonic / fundamental after t_f", text,
                 None if h0 is None else h0["ratio"]]]
    ok = h0 is not None and h0["ratio"] >= SQUARE_RATIO
    for name in ("fig5-root", "fig5-all"):
        e = by.get(name)
        if e is None:
            continue
        h = e.get("command_harmonic3")
        measured.append([name, "command's 3rd harmonic / fundamental after t_f",
                         "at rest" if h is None else f"{h['ratio']:.3f}",
                         None if h is None else h["ratio"]])
        less = h is None or (h0 is not None and h["ratio"] < h0["ratio"])
        ok = ok and less
    return _result(HOLDS if ok else NOT_HOLD, measured)


def critical_overshoot(by: dict[str, dict]) -> dict:
    mine = [by[n] for n in ("fig6-angle", "fig6-all") if n in by]
    others = [by[n] for n in ("fig5-angle", "fig5-root", "fig5-all", "fig7-angle", "fig7-all")
              if n in by]
    if not mine or not others:
        return _result(NOT_RUN, [])
    measured = [[e["case"], "overshoot", _deg(_fig(e, "overshoot_deg")), _fig(e, "overshoot_deg")]
                for e in (*mine, *others)]
    vals_mine = [_fig(e, "overshoot_deg") for e in mine]
    vals_other = [_fig(e, "overshoot_deg") for e in others]
    if any(v is None for v in (*vals_mine, *vals_other)):
        return _result(NOT_RUN, measured)
    ok = max(vals_mine) < min(vals_other)      # type: ignore[type-var]
    return _result(HOLDS if ok else NOT_HOLD, measured)


def torque_shaping(by: dict[str, dict]) -> dict:
    measured, ok, pairs = [], True, 0
    for fb, _s, _c, rs, rc in _residual_pairs(by, "fig7", "fig5"):
        if rc == 0:                     # a ratio to case 2's is undefined
            continue
        pairs += 1
        measured.append([f"fig7-{fb} vs fig5-{fb}", "residual RMS root strain",
                         f"{_ue(rs)} vs {_ue(rc)} ({rs / rc:.2f}× case 2's)", rs / rc])
        ok = ok and rs <= SHAPING_RATIO * rc
    if not pairs:
        return _result(NOT_RUN, [])
    return _result(HOLDS if ok else NOT_HOLD, measured)


def _first_mode(e: dict) -> dict | None:
    matched = [m for m in e.get("identified") or [] if m.get("predicted_frequency_hz")]
    return min(matched, key=lambda m: m["frequency_hz"]) if matched else None


def damping(by: dict[str, dict]) -> dict:
    measured, ok, n = [], True, 0
    for name in ("fig4-angle", "fig4-all", "fig5-angle", "fig5-all"):
        e = by.get(name)
        if e is None:
            continue
        m = _first_mode(e)
        if m is None:
            measured.append([name, "ERA first mode", "not identified", None])
            ok = False
            n += 1
            continue
        z, zp = m["damping_percent"], m["predicted_damping_percent"]
        measured.append([name, "first mode damping, identified vs predicted",
                         f"{_pct(z)} vs {_pct(zp)} at {m['frequency_hz']:.3f} Hz", z])
        ok = ok and z >= DAMPING_FACTOR * zp and z >= zp + DAMPING_POINTS
        n += 1
    if not n:
        return _result(NOT_RUN, [])
    return _result(HOLDS if ok else NOT_HOLD, measured)


def time_varying(by: dict[str, dict]) -> dict:
    got = _need(by, "steel-design-all", "steel-tv-all")
    if got is None:
        return _result(NOT_RUN, [])
    const, tv = got
    measured, better = [], False
    for key, fmt in (("residual_rms_root_strain", _ue), ("final_error_deg", _deg)):
        a, b = _fig(const, key), _fig(tv, key)
        if a is None or b is None:
            return _result(NOT_RUN, measured)
        measured.append(["steel-tv-all vs steel-design-all", key.replace("_", " "),
                         f"{fmt(b)} vs {fmt(a)}", b])
        better = better or abs(b) * TV_FACTOR < abs(a)
    return _result(NOT_HOLD if better else HOLDS, measured)


Rule = Callable[[dict[str, dict]], dict]

CLAIMS: tuple[tuple[str, str, str, str, Rule], ...] = (
    ("strain-residual",
     "The addition of the root strain feedback ... is a very effective factor for reducing "
     "residual vibration.", "Fig. 4",
     f"holds if every strain-feedback run's residual RMS root strain is at most "
     f"{STRAIN_RESIDUAL_RATIO:g}× the angle-only run's (fig4-root, fig4-all vs fig4-angle)",
     lambda by: strain_residual(by, "fig4-angle", ("fig4-root", "fig4-all"))),
    ("peak-strain",
     "When all three strains are used, the maximum peak strain is reduced slightly more.",
     "Fig. 4",
     f"holds if fig4-all's peak root strain is below fig4-root's by more than 0 and less than "
     f"{SLIGHT_PERCENT:g} %",
     lambda by: peak_strain(by, "fig4-root", "fig4-all", slight=True, also="fig4-angle")),
    ("panel-overshoot",
     "When only angle feedback is used, some overshoot for the angle measurement is observed "
     "[for the panel], in contrast to the steel beam.", "Figs. 4, 5",
     f"holds if fig5-angle overshoots by at least {PANEL_OVERSHOOT * 100:g} % of its slew angle "
     f"and fig4-angle by at most {STEEL_OVERSHOOT * 100:g} % of its", panel_overshoot),
    ("panel-square",
     "The control torque appears to be a square signal ... The addition of strain feedback "
     "... produces a less irregular control signal.", "Fig. 5",
     f"holds if fig5-angle's command after t_f has a third harmonic at least {SQUARE_RATIO:g}× "
     "its fundamental (a square wave's is 1/3, a sine's 0) and each strain-feedback run's "
     "ratio is lower (or its command at rest)", panel_square),
    ("critical-overshoot",
     "Some overshoot is still observed ... but nevertheless the overall closed-loop response is "
     "improved over any of the other cases shown.", "Fig. 6",
     "holds if the largest overshoot of the critically damped runs (fig6-*) is below the "
     "smallest of the panel's other runs (fig5-*, fig7-*)", critical_overshoot),
    ("critical-peak-strain",
     "Further reduction of the peak strain is obtained when strain information is also used.",
     "Fig. 6", "holds if fig6-all's peak root strain is below fig6-angle's",
     lambda by: peak_strain(by, "fig6-angle", "fig6-all", slight=False)),
    ("torque-shaping",
     "The performance of the system with torque shaping is tremendously improved over case 2 "
     "... very small residual vibration.", "Fig. 7 vs Fig. 5",
     f"holds if each torque-shaped run's residual RMS root strain is at most {SHAPING_RATIO:g}× "
     "case 2's with the same feedback (fig7-angle vs fig5-angle, fig7-all vs fig5-all)",
     torque_shaping),
    ("shaping-strain-peak",
     "The inclusion of strain information produced a slight reduction in the peak strain but is "
     "not very significant.", "Fig. 7",
     f"holds if fig7-all's peak root strain is below fig7-angle's by more than 0 and less than "
     f"{SLIGHT_PERCENT:g} %", lambda by: peak_strain(by, "fig7-angle", "fig7-all", slight=True)),
    ("shaping-vs-critical",
     "By adding the torque shaping, a faster slew rate is achieved than in the critically damped "
     "case, with similar performance.", "Fig. 7 vs Fig. 6",
     f"holds if each torque-shaped run's t_f is shorter than the critically damped run's with the "
     f"same feedback and its residual RMS root strain at most {SIMILAR_FACTOR:g}× that run's",
     shaping_vs_critical),
    ("identified-damping",
     "The predicted modal damping for the first mode is considerably lower than the "
     "experimental value ... about 15 times the predicted values [for the panel].",
     "Tables 4, 5",
     f"holds if, in every run of Table 3's gains (fig4-angle, fig4-all, fig5-angle, fig5-all), "
     f"ERA's first matched mode has at least {DAMPING_FACTOR:g}× and {DAMPING_POINTS:g} point "
     "more damping than the model predicts for it", damping),
    ("time-varying",
     "The additional time-varying feedback does not significantly improve performance [at the "
     "steel beam's slew rate].", "text after Table 5",
     f"holds unless steel-tv-all's residual RMS root strain or final error is {TV_FACTOR:g}× "
     "smaller than steel-design-all's", time_varying),
    ("default-law-strain",
     "labrig (not the paper): the shipped default law shows the paper's result, strain "
     "feedback lowering the residual vibration, on both rigs.", "labrig",
     f"holds if steel-design-all's and panel-design-all's residual RMS root strain are at most "
     f"{STRAIN_RESIDUAL_RATIO:g}× their angle-only runs'",
     lambda by: _both(strain_residual(by, "steel-design-angle", ("steel-design-all",)),
                      strain_residual(by, "panel-design-angle", ("panel-design-all",)))),
)


def _both(a: dict, b: dict) -> dict:
    measured = a["measured"] + b["measured"]
    if NOT_RUN in (a["verdict"], b["verdict"]):
        return _result(NOT_RUN, measured)
    return _result(HOLDS if a["verdict"] == b["verdict"] == HOLDS else NOT_HOLD, measured)


def score(entries: list[dict]) -> list[dict[str, Any]]:
    """The scoreboard of one reading's entries (labrig.reproduce.measure.record)."""
    by = {e["case"]: e for e in entries if e.get("ok")}
    out = []
    for cid, claim, source, rule, fn in CLAIMS:
        r = fn(by)
        out.append({"id": cid, "claim": claim, "source": source, "rule": rule,
                    "verdict": r["verdict"],
                    "measured": [{"run": m[0], "what": m[1], "text": m[2], "value": m[3]}
                                 for m in r["measured"]]})
    return out
