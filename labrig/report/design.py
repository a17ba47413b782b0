"""What ``labrig design`` reports: gains as Table 3, predicted modes as Tables 4–5, beside the
paper.

The comparison closes the loop on this rig's model for each feedback choice (angle, angle + root
strain, all): with labrig's design gains (the rig file's own weights, or Table 2's with
``--gains table2``), with the paper's own Table 3 gains and, where the rig file has them, Table 3's
critically damped gains (all through the rig file's command scale κ,
``signal_chain.command_scale``), and lists the paper's "Analysis" column.

Stability. A closed-loop mode with negative damping carries ``"stable": false`` in the JSON and
the mark UNSTABLE on its row; the top-level ``unstable`` lists every such mode (and any real pole
in the right half-plane) with its feedback choice and gains, and the screen says which closed
loops those are. ``labrig slew`` refuses to arm such a loop
(labrig.analysis.run_modes.predicted_unstable).
"""

from __future__ import annotations

import time

import numpy as np

from labrig.config import RigConfig
from labrig.control import FEEDBACK_CHOICES, design, feedback_mask, match_modes, modal_table
from labrig.control.design import closed_loop_matrix
from labrig.control.modes import damping_text, is_unstable, unstable_poles

_PAPER_ROWS = {"angle": "analysis_angle", "all": "analysis_all"}


def _mode(m) -> dict:
    """A closed-loop mode's dict: with ``"stable": False`` added when its damping is negative."""
    out = m.as_dict()
    if is_unstable(m):
        out["stable"] = False
    return out


def _modes(ms, *, closed: bool = True) -> list[dict]:
    return [_mode(m) if closed else m.as_dict() for m in ms]


def _unstable_entries(A: np.ndarray, feedback: str, gains: str) -> list[dict]:
    modes, real = unstable_poles(A)
    return ([{"feedback": feedback, "gains": gains, **m.as_dict()} for m in modes]
            + [{"feedback": feedback, "gains": gains, "real_pole_per_s": r} for r in real])


def _paper_modes(cfg: RigConfig, key: str) -> list[dict]:
    pm = getattr(cfg.paper, key)
    return [{"frequency_hz": f, "damping_percent": z}
            for f, z in zip(pm.frequency_hz, pm.damping_percent)]


def design_report(cfg: RigConfig, *, feedback: str | None = None, torque_shaping: bool = False,
                  velocity_gains: bool | None = None, schedule_dt: float = 1e-3,
                  gains: str = "design") -> dict:
    """Everything ``labrig design --json`` prints (one JSON-ready dict). ``gains`` names the
    weights ``cfg`` holds (``design``: the rig file's; ``table2``: ``with_gains(cfg, "table2")``),
    for the report only."""
    t_start = time.perf_counter()
    d = design(cfg, feedback=feedback, torque_shaping=torque_shaping, velocity_gains=velocity_gains)
    sched = d.gain_schedule(dt=schedule_dt)
    wall = time.perf_counter() - t_start
    ol, ol_real = d.open_loop_modes()
    cl, cl_real = d.closed_loop_modes()
    ab, ab_real = modal_table(d.Abar)

    comparisons, unstable = _comparisons(cfg, d)
    ts = None
    if d.torque is not None:
        ts = {"constant": d.torque.constant, "rate_weight": d.torque.r_v,
              "command_weight": d.torque.q_u, "g_y": d.torque.g_y.tolist(),
              "dc_gain": d.torque.dc_gain.tolist(),
              "paper_constant": cfg.paper.torque_shaping_constant}
    return {
        "rig": cfg.name,
        "source": cfg.source,
        "gains": gains,
        "weights": {"Q": list(cfg.controller.Q), "R": cfg.controller.R},
        "feedback": d.feedback,
        "velocity_gains": d.velocity_gains,
        "torque_shaping": ts,
        "units": {"e": "e_1 = c_p·θ (machine units), e_k = c_s·ε (V at the bridge); then ė",
                  "u": "controller output in machine units; armature e_a = command_scale·u volts",
                  "command_scale_v_per_mu": cfg.signal_chain.command_scale,
                  "weight_scale": cfg.controller.weight_scale,
                  "state": d.plant.state_names},
        "A": d.A.tolist(), "B": d.B.tolist(), "C": d.C.tolist(), "Q": d.Q.tolist(),
        "R": d.R.tolist(),
        "P_ss": d.P.tolist(), "K": d.K.tolist(),
        "g_ss": d.g_ss.tolist(),
        "g_retained": d.g_retained.tolist(),
        "care_residual": d.residual,
        "open_loop_modes": _modes(ol, closed=False), "open_loop_real_poles": ol_real,
        "closed_loop_modes": _modes(cl), "closed_loop_real_poles": cl_real,
        "full_state_modes": _modes(ab), "full_state_real_poles": ab_real,
        "comparison": comparisons,
        "unstable": unstable,
        "schedule": {"dt_s": schedule_dt, "t_f_s": sched.t_f, "freeze_s": sched.freeze,
                     "points": int(len(sched.Kx) + len(sched.Lff)),
                     "max_abs_g_start": float(np.abs(sched.g[0]).max()),
                     "max_abs_g_at_freeze": float(np.abs(sched.g[-1]).max())},
        "design_wall_s": wall,
        "paper": {"gains": cfg.paper.gains,
                  "critically_damped_gains": cfg.paper.critically_damped.gains,
                  "table2_weights": ({"Q": cfg.paper.weights.Q, "R": cfg.paper.weights.R}
                                     if cfg.paper.weights.Q else None),
                  "analysis_angle": _paper_modes(cfg, "analysis_angle"),
                  "analysis_all": _paper_modes(cfg, "analysis_all"),
                  "experiment_angle": _paper_modes(cfg, "experiment_angle"),
                  "experiment_all": _paper_modes(cfg, "experiment_all"),
                  "torque_shaping_constant": cfg.paper.torque_shaping_constant},
    }


def _matched(modes: list, ref_hz: list[float]) -> list[dict | None]:
    return [_mode(m) if m else None for m in match_modes(modes, ref_hz)]


def _comparisons(cfg: RigConfig, d) -> tuple[dict, list[dict]]:
    """For each feedback choice, the closed loop with labrig's gains and with the paper's Table 3
    gains on this rig's model, beside the paper's Tables 4-5; and every unstable mode of them."""
    comparisons = {}
    unstable: list[dict] = []
    n_e = d.n_e
    paper_g = np.asarray(cfg.paper.gains, dtype=float)
    crit_g = np.asarray(cfg.paper.critically_damped.gains, dtype=float)
    for fb in FEEDBACK_CHOICES:
        mask = d.mask_for(fb)
        A_ours = d.closed_loop(mask)
        ours, _ = modal_table(A_ours)
        unstable += _unstable_entries(A_ours, fb, "labrig")
        entry = {"labrig": _modes(ours)}
        paper_modes = None
        if paper_g.size == n_e:
            g_full = np.concatenate([paper_g * feedback_mask(fb, n_e - 1), np.zeros(n_e)])
            A_paper = closed_loop_matrix(d.A, d.B, d.C, g_full)
            paper_modes = modal_table(A_paper)[0]
            unstable += _unstable_entries(A_paper, fb, "paper")
            entry["paper_gains_on_model"] = _modes(paper_modes)
        if crit_g.size == n_e:
            g_full = np.concatenate([crit_g * feedback_mask(fb, n_e - 1), np.zeros(n_e)])
            A_crit = closed_loop_matrix(d.A, d.B, d.C, g_full)
            crit_modes, crit_real = modal_table(A_crit)
            unstable += _unstable_entries(A_crit, fb, "paper-critical")
            entry["paper_critical_gains_on_model"] = _modes(crit_modes)
            entry["paper_critical_real_poles"] = crit_real
        if fb in _PAPER_ROWS:
            ref = _paper_modes(cfg, _PAPER_ROWS[fb])
            entry["paper"] = ref
            ref_hz = [r["frequency_hz"] for r in ref]
            entry["labrig_matched"] = _matched(ours, ref_hz)
            if paper_modes is not None:
                entry["paper_gains_matched"] = _matched(paper_modes, ref_hz)
            entry["experiment"] = _paper_modes(cfg, "experiment_angle" if fb == "angle" else
                                               "experiment_all")
        comparisons[fb] = entry
    return comparisons, unstable


def _fmt_mode(m: dict | None) -> str:
    if m is None:
        return "      —      "
    z = m["damping_percent"]
    return f"{m['frequency_hz']:6.3f} Hz {damping_text(z) if is_unstable(m) else f'{z:.2f}':>5} %"


def _stability_lines(unstable: list[dict]) -> list[str]:
    """Which closed loops of the table are unstable, and what that means for ``labrig slew``."""
    if not unstable:
        return ["  stability: every closed loop above is stable (no mode with negative damping)"]
    groups: dict[tuple[str, str], list[str]] = {}
    for u in unstable:
        what = (f"{u['frequency_hz']:.3f} Hz at {damping_text(u['damping_percent'])} %"
                if "frequency_hz" in u else f"a real pole at {u['real_pole_per_s']:+.3g} 1/s")
        groups.setdefault((u["feedback"], u["gains"]), []).append(what)
    lines = ["  UNSTABLE closed loops (negative damping; `labrig slew` refuses to arm them unless "
             "--allow-unstable):"]
    for (fb, gains), whats in groups.items():
        who = {"labrig": "labrig's design gains", "paper": "the paper's Table 3 gains"}.get(
            gains, "Table 3's critically damped gains")
        lines.append(f"    {fb} feedback with {who}: {', '.join(whats)}")
    return lines


def format_design(rep: dict) -> str:
    """The human-readable screen of ``labrig design``."""
    n_e = len(rep["g_ss"]) // 2
    names = ["e1 (angle)"] + [f"e{i + 2} (strain {i + 1})" for i in range(n_e - 1)]
    weights = "Table 2's weights" if rep["gains"] == "table2" else "the rig file's weights"
    out = [f"labrig design — rig {rep['rig']} ({rep['source']}), feedback {rep['feedback']}, "
           f"{weights}" + (", torque shaping" if rep["torque_shaping"] else "")]
    units = rep["units"]
    out.append(f"units: u in machine units, e_a = {units['command_scale_v_per_mu']:g} V/MU · u; "
               f"Q = s² × diag({', '.join(f'{q:g}' for q in rep['weights']['Q'])}), "
               f"R = {rep['weights']['R']:g} (s = {units['weight_scale']:g}, inferred)")
    out.append(f"CARE residual {rep['care_residual']:.1e} (relative)")
    out.append("")
    crit = rep["paper"]["critically_damped_gains"]
    out.append("Gains on e (Table 3 form: u = g·e)        labrig        paper"
               + ("  critically damped" if crit else ""))
    paper = rep["paper"]["gains"]
    for i, name in enumerate(names):
        pv = f"{paper[i]:10.2f}" if i < len(paper) else "        —"
        cv = f" {crit[i]:12.2f}" if i < len(crit) else ""
        out.append(f"  g_ss{i + 1}  {name:<22} {rep['g_ss'][i]:12.4g} {pv}{cv}")
    out.append("Rate gains on ė (dropped unless --velocity-gains, as the paper does)")
    out.append("  " + "  ".join(f"{v:.4g}" for v in rep["g_ss"][n_e:]))
    if rep["torque_shaping"]:
        ts = rep["torque_shaping"]
        out.append(f"Torque shaping: u̇ = {ts['constant']:.3f}·u + g_y·(e, ė); rate weight "
                   f"{ts['rate_weight']:.4g} (R, on u̇), command weight {ts['command_weight']:.4g} "
                   f"(on u, placing the pole); paper constant {ts['paper_constant']}")
        out.append("  g_y: " + "  ".join(f"{v:.4g}" for v in ts["g_y"]))
    out.append("")
    out.append("Closed-loop flexible modes (Tables 4–5 'Analysis')")
    out.append("  feedback     mode   labrig design      paper gains here   paper analysis")
    for fb, entry in rep["comparison"].items():
        ours = list(entry.get("labrig_matched") or entry["labrig"][:3])
        theirs = list(entry.get("paper_gains_matched")
                      or entry.get("paper_gains_on_model", [None] * 3)[:3])
        ref = entry.get("paper", [])
        # An unstable mode the matched rows leave out gets a row of its own: every one is shown.
        pairs = ((ours, entry["labrig"]), (theirs, entry.get("paper_gains_on_model", [])))
        for shown, every in pairs:
            extra = [m for m in every if is_unstable(m) and m not in shown]
            shown += extra
        n_rows = max(len(ours), len(theirs) if len(theirs) > 3 else 0, 1)
        ours += [None] * (n_rows - len(ours))
        theirs += [None] * (n_rows - len(theirs))
        for k in range(n_rows):
            mark = [name for name, m in (("labrig design", ours[k]), ("paper gains", theirs[k]))
                    if m is not None and is_unstable(m)]
            out.append(f"  {fb if k == 0 else '':<12} {k + 1:>4}   {_fmt_mode(ours[k])}"
                       f"   {_fmt_mode(theirs[k])}"
                       f"   {_fmt_mode(ref[k] if k < len(ref) else None)}"
                       + (f"   UNSTABLE ({', '.join(mark)})" if mark else ""))
    for fb, entry in rep["comparison"].items():
        if "paper_critical_gains_on_model" in entry:
            modes = entry["paper_critical_gains_on_model"][:3]
            real = entry["paper_critical_real_poles"]
            out.append(f"  critically damped gains, {fb}: "
                       + ", ".join(_fmt_mode(m).strip() for m in modes)
                       + ("; real poles " + ", ".join(f"{p:.3f}" for p in real) + " 1/s"
                          if real else ""))
    out.extend(_stability_lines(rep["unstable"]))
    out.append("  open loop: " + ", ".join(_fmt_mode(m) for m in rep["open_loop_modes"]))
    out.append(f"  rigid/real poles with {rep['feedback']} feedback: "
               + ", ".join(f"{p:.3f}" for p in rep["closed_loop_real_poles"]) + " 1/s")
    s = rep["schedule"]
    out.append("")
    out.append(f"Time-varying schedule: {s['points']} points at {1 / s['dt_s']:g} Hz over "
               f"t_f = {s['t_f_s']:g} s, multiplier frozen {s['freeze_s']:g} s before t_f; "
               f"max|g(t)| {s['max_abs_g_start']:.3g} at start, {s['max_abs_g_at_freeze']:.3g} at "
               "the freeze")
    out.append(f"design took {rep['design_wall_s'] * 1e3:.0f} ms")
    return "\n".join(out)
