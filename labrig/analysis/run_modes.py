"""The closed-loop modes of one run: identified from the record (ERA) against the model's
prediction.

This is the paper's Tables 4–5 for every slew: after t_f the reference no longer moves, so the
response is a free decay of the closed loop, and ERA (labrig.analysis.era) on the angle and the
strains gives its modes. The prediction is the design model (3 modes, no backlash, no drag)
closed with the constant gains the loop ran (Table 3's or labrig's, with the rate gains if they
were fed back): ``modal_table(A + B g C)``. The identified modes are matched to the predicted
ones by frequency.

The same prediction, made before a run, is what ``labrig slew`` refuses to arm when it is unstable
(``predicted_unstable``; labrig.loop.preflight's ``check_request``).
"""

from __future__ import annotations

import numpy as np

from labrig.analysis.era import dominant, era
from labrig.control.design import Design, closed_loop_matrix
from labrig.control.modes import damping_text, modal_table, nearest_unique, unstable_poles

MIN_WINDOW_S = 2.0      # shorter free decays do not hold a 0.3 Hz mode's period twice
MATCH_RATIO = 1.3       # an identified mode is the predicted one within 30 % in frequency

Torque = tuple[float, np.ndarray]       # (a, g_y) of the torque-shaping state u̇ = a·u + g_y·y


def predicted_modes(d: Design, g: np.ndarray, torque: Torque | None = None) -> list[dict]:
    """Flexible modes of the design model closed with the constant output gains g on (e, ė), or,
    with torque shaping, with the command as a state: u̇ = a·u + g_y·(e, ė) (torque = (a, g_y))."""
    Acl = closed_loop_matrix(d.A, d.B, d.C, g, torque)
    modes, _ = modal_table(Acl)
    return [{k: float(v) for k, v in m.as_dict().items()} for m in modes]


def predicted_unstable(d: Design, g: np.ndarray, torque: Torque | None = None) -> list[dict]:
    """The poles of that same closed loop (the design model with the gains a run will use) that
    make it unstable: modes with negative damping ({frequency_hz, damping_percent}) and real poles
    in the right half-plane ({real_pole_per_s}). Empty when the loop is stable. For the
    time-varying law, pass the constant gains it ends on (the schedule's gains act over [0, t_f]
    only)."""
    modes, real = unstable_poles(closed_loop_matrix(d.A, d.B, d.C, g, torque))
    return ([{k: float(v) for k, v in m.as_dict().items()} for m in modes]
            + [{"real_pole_per_s": float(r)} for r in real])


def describe_unstable(poles: list[dict], *, most: int = 3) -> str:
    """The unstable poles in words, at most ``most`` of them (a bounded line):
    '7.215 Hz at -3.20 % damping, a real pole at +0.51 1/s'."""
    words = [f"{p['frequency_hz']:.3f} Hz at {damping_text(p['damping_percent'])} % damping"
             if "frequency_hz" in p else f"a real pole at {p['real_pole_per_s']:+.3g} 1/s"
             for p in poles[:most]]
    more = len(poles) - most
    return ", ".join(words) + (f" and {more} more" if more > 0 else "")


def run_modes(t: np.ndarray, channels: np.ndarray, t_from: float, dt: float,
              predicted: list[dict] | None, *, n: int = 3) -> dict | None:
    """Identified modes of the record from ``t_from`` on (channels: samples × (angle, strains)),
    each beside the predicted mode nearest in frequency. None when the free decay is too short."""
    keep = (t >= t_from) & np.all(np.isfinite(channels), axis=1)
    if np.count_nonzero(keep) * dt < MIN_WINDOW_S:
        return None
    ident = dominant(era(channels[keep], dt, order=16), n, min_energy=0.01)
    rows = []
    pred = list(predicted or [])
    strongest = sorted(ident, key=lambda md: -md.energy)     # the strongest mode picks first
    picks = nearest_unique([m.frequency_hz for m in strongest], [p["frequency_hz"] for p in pred],
                           max_ratio=MATCH_RATIO)
    pairs = {id(m): pred[j] for m, j in zip(strongest, picks) if j is not None}
    for m in ident:
        p = pairs.get(id(m))
        rows.append({"frequency_hz": m.frequency_hz, "damping_percent": m.damping_percent,
                     "energy": m.energy,
                     "predicted_frequency_hz": None if p is None else p["frequency_hz"],
                     "predicted_damping_percent": None if p is None else p["damping_percent"]})
    return {"from_s": float(t_from), "to_s": float(t[keep][-1]), "identified": rows}
