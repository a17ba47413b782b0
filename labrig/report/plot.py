"""``labrig plot``: recorded slews drawn in the paper's layout (Figs. 4–7).

One column per run (the sensor feedback of each is what the paper puts across the top of its
figures), and three kinds of row: the hub angle with its target, the strain of the chosen gauges
(the root gauge by default), and the motor command. ``units="si"`` draws degrees, µε and the
motor's volts e_a; ``units="volts"`` draws the sensor chain's volts, as the paper's vertical axes
are ("The vertical axis is in volts", the discussion of Fig. 4): the pot's and the bridges'
converter channels (the rig's ``wiring.pot_channel`` and ``wiring.strain_channels``: the pot's
e_p of Eq. 21 and the bridges' e_o of Eq. 24 after their amplifiers, offsets and all) and the
command at the DAC (the analog computer's output: e_a over the motor amplifier's gain,
``signal_chain.motor_gain``, 2.7 on the paper's rig). ``overlay=True``
draws every run on one column of shared axes, with a legend.

A recording is input: a missing directory, one that is not a recording, a torn one (never
finalised) or one whose samples cannot be read is BadInput, one line naming the run and why. A
finalised run whose samples were cut after the fact (an interrupted copy) is drawn as far as it
reaches, its title saying how many rows of how many survive.

t_f (the slew time), each interlock, each stop request and, on a run that did not end ``ok``, the
safe stop are vertical lines in every row. Titles come from the run's meta.json: rig, law (the
gains' source, time-varying, torque shaping), feedback and start date.

The figure is built on ``matplotlib.figure.Figure`` with its own Agg canvas, never through
pyplot: pyplot's global state would pick a backend from the environment (and need a display for
an interactive one), and would keep every figure alive in the process of a caller that draws many.

Public: :func:`figure` (a Figure, for a caller that embeds it) and :func:`draw` (the file). Each
drawn line and axes carries a ``gid`` naming its run and row (``run0:angle``, ``col0:strain_1``,
``run0:t_f``…), and each marker's name above the top panel ``col0:marker``, so a caller or a test
can find the data it was given. Every line holds every sample of its window, in every format.

The layout is a fixed grid whose margins are computed from what the figure holds (see
"geometry" below), not matplotlib's constrained layout, which measured every text again on every
save: the drawing's CPU halved (issue 17).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from labrig.errors import SOURCE_CHARS, BadInput, RecordingError, clip, show
from labrig.record import Run, load, shown_path
from labrig.report.runs import start_time

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["FORMATS", "UNITS", "PlotResult", "draw", "figure", "gauge_indices", "load_run",
           "where"]

UNITS = ("si", "volts")
FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
DEFAULT_NAME = "plot.png"
TITLE_CHARS = 90               # a title from a recording's meta: one bounded line
DPI = 110

# The feedback as the paper's figures head their columns.
_FEEDBACK_WORDS = {"angle": "angle feedback", "angle+root": "angle + root strain feedback",
                   "all": "angle + all strains feedback"}
_MARKER_STYLE: dict[str, dict[str, Any]] = {
    "t_f": dict(color="0.45", linestyle="--", linewidth=0.9),
    "interlock": dict(color="tab:red", linestyle="-", linewidth=1.1),
    "stop": dict(color="tab:orange", linestyle="-.", linewidth=1.1),
    "safe": dict(color="black", linestyle=":", linewidth=1.1),
}


@dataclass(frozen=True)
class PlotResult:
    """What :func:`draw` wrote: the file, its format, and the panels drawn (``"<column>: <row>"``,
    column by column, rows top to bottom)."""

    path: Path
    panels: list[str]
    format: str = "png"
    units: str = "si"
    runs: list[Path] = field(default_factory=list)
    t_from: float | None = None
    t_to: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"path": os.fspath(self.path), "format": self.format, "units": self.units,
                "runs": [os.fspath(p) for p in self.runs], "from_s": self.t_from,
                "to_s": self.t_to, "panels": list(self.panels)}


@dataclass
class _Row:
    key: str                   # "angle", "strain_<k>", "command"
    label: str                 # the y axis label, with its unit
    y: np.ndarray
    target: np.ndarray | None = None


@dataclass
class _Marker:
    kind: str                  # t_f, interlock, stop, safe
    t: float
    text: str


@dataclass
class _Prepared:
    run: Run
    name: str
    title: str
    short: str                 # one line, for an overlay's legend
    t: np.ndarray
    rows: list[_Row]
    markers: list[_Marker]


# --- reading --------------------------------------------------------------------------------

def where(path: str | os.PathLike[str]) -> str:
    """A path as an error line names it: bounded, and on one line whatever its characters."""
    return clip(shown_path(path), SOURCE_CHARS)


def _name(run: Run) -> str:
    return clip(run.path.name or os.fspath(run.path), TITLE_CHARS)


def load_run(path: str | os.PathLike[str] | Run) -> Run:
    """A finished recording, or BadInput naming the run and why (missing, not a recording, torn:
    never finalised, samples unreadable, no rows)."""
    if isinstance(path, Run):
        run = path
    else:
        d = Path(path)
        shown = where(d)
        if not d.exists():
            raise BadInput(f"labrig plot: {shown}: no such run directory")
        if not d.is_dir():
            raise BadInput(f"labrig plot: {shown}: not a run directory (a file)")
        try:
            run = load(d)
        except RecordingError as exc:
            raise BadInput(f"labrig plot: {shown}: not a readable recording: "
                           f"{clip(str(exc), 2 * SOURCE_CHARS)}") from None
    shown = where(run.path)
    if run.meta.get("exit_status") == "incomplete":
        raise BadInput(f"labrig plot: {shown}: a torn recording (meta.json never finalised: the "
                       "run did not close)")
    if run.n_rows == 0:
        raise BadInput(f"labrig plot: {shown}: the recording holds no samples")
    return run


def _section(meta: dict[str, Any], *keys: str) -> Any:
    v: Any = meta
    for k in keys:
        v = v.get(k) if isinstance(v, dict) else None
    return v


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def _gauge_label(name: str) -> str:
    # "0.22l" as the paper writes a position: 0.22ℓ (a bare l reads as a one or an I).
    head = name[:-1]
    return f"{head}ℓ" if name.endswith("l") and _float(head) is not None else name


def _float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _gauge_names(run: Run) -> list[str]:
    """The gauges' names as the rig file gives them (labrig.config.Beam.names): its gauge_names,
    else ``root``, ``0.22l``… from the positions; else the column numbers."""
    beam = _section(run.meta, "rig", "beam") or {}
    names = beam.get("gauge_names") if isinstance(beam, dict) else None
    positions = beam.get("gauges") if isinstance(beam, dict) else None
    n = _n_gauges(run)
    if isinstance(names, list) and len(names) == n and all(isinstance(s, str) for s in names):
        return [clip(s, 32) for s in names]
    if (isinstance(positions, list) and len(positions) == n
            and all(_number(p) is not None for p in positions)):
        return ["root" if p == 0 else f"{p:g}l" for p in positions]
    return [f"strain_{k}" for k in range(n)]


def _n_gauges(run: Run) -> int:
    n = 0
    while f"strain_{n}" in run.columns:
        n += 1
    return n


def _have(n: int) -> str:
    return f"it has {n} gauges: 0..{n - 1}" if n else "it recorded no strain gauge"


def _root_gauge(run: Run) -> int:
    positions = _section(run.meta, "rig", "beam", "gauges")
    if isinstance(positions, list) and len(positions) == _n_gauges(run) and positions:
        vals = [_number(p) for p in positions]
        finite = [v for v in vals if v is not None]
        if len(finite) == len(vals):
            return finite.index(min(finite))
    return 0


def gauge_indices(spec: str, run: Run) -> list[int]:
    """``--gauges``' text as the recording's gauge indices (its ``strain_<k>`` columns).

    A comma-separated list of: a gauge's name as the rig file has it (``root``, ``0.22l``,
    ``0.5l``, or the rig's ``beam.gauge_names``); its position as a fraction of the length, with a
    decimal point (``0.22``, ``0.5``, ``0.0``); its column number without one (``0`` is
    ``strain_0``, the first gauge), or ``strain_<k>``; ``all`` for every gauge.
    """
    n = _n_gauges(run)
    names = _gauge_names(run)
    positions = _section(run.meta, "rig", "beam", "gauges")
    positions = positions if isinstance(positions, list) and len(positions) == n else []
    out: list[int] = []
    items = [s.strip() for s in spec.split(",")]
    if not spec.strip() or any(not s for s in items):
        raise BadInput(f"labrig plot: --gauges: an empty item in {show(spec)} (e.g. root,0.22,0.5)")
    for item in items:
        low = item.lower()
        if low == "all":
            found = list(range(n))
        elif low in [s.lower() for s in names]:
            found = [[s.lower() for s in names].index(low)]
        elif low.startswith("strain_") and low[7:].isdigit():
            found = [int(low[7:])]
        elif item.isdigit():
            found = [int(item)]
        else:
            x = _float(low[:-1] if low.endswith("l") else low)
            x = math.nan if x is None else x
            match = [k for k, p in enumerate(positions)
                     if _number(p) is not None and math.isfinite(x) and abs(float(p) - x) < 1e-9]
            if not match:
                raise BadInput(
                    f"labrig plot: --gauges: {show(item)} names no gauge of "
                    f"{where(run.path)} (its gauges: {', '.join(names) or 'none'}; or a "
                    f"position, a column number, all; {_have(n)})")
            found = match
        for k in found:
            if not 0 <= k < n:
                raise BadInput(f"labrig plot: --gauges: {show(item)}: no column strain_{k} in "
                               f"{where(run.path)} ({_have(n)})")
            if k not in out:
                out.append(k)
    return out


# --- what each run draws -------------------------------------------------------------------

def _law(meta: dict[str, Any]) -> str:
    gains: dict[str, Any] = meta["gains"] if isinstance(meta.get("gains"), dict) else {}
    source = gains["source"] if isinstance(gains.get("source"), str) else "unknown law"
    words = [source + (" gains" if source in ("paper", "design") else "")]
    if gains.get("time_varying") is True:
        words.append("time-varying")
    if gains.get("torque_shaping") is True:
        words.append("torque shaping")
    return clip(" ".join(words), 40)


def _date(meta: dict[str, Any]) -> str:
    t = start_time(meta)
    if t is None:
        return "date unknown"
    return t.astimezone(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def _titles(run: Run) -> tuple[str, str]:
    meta = run.meta
    rig = _section(meta, "rig", "name")
    rig = clip(rig, 32) if isinstance(rig, str) else "rig unknown"
    feedback = _section(meta, "gains", "feedback")
    fb = _FEEDBACK_WORDS.get(feedback, f"{clip(str(feedback), 20)} feedback"
                             if isinstance(feedback, str) else "feedback unknown")
    status = meta.get("exit_status")
    end = "" if status == "ok" else f" · stopped: {clip(str(status), 24)}"
    if meta.get("truncated"):
        # A finalised run cut after the fact (a copy interrupted, disk trouble): what survives.
        expected = meta.get("n_rows")
        end += (f" · truncated: {run.n_rows} of {expected} rows"
                if isinstance(expected, int) and expected > run.n_rows else " · truncated")
    title = f"{fb}\n{rig} · {_law(meta)} · {_date(meta)}{end}\n{_name(run)}"
    short = f"{rig} · {_law(meta)} · {fb}{end}"
    return title, short


def _column(run: Run, name: str, why: str) -> np.ndarray:
    if name not in run.columns:
        raise BadInput(f"labrig plot: {where(run.path)}: the recording has no column "
                       f"{name!r} ({why})")
    return np.asarray(run.columns[name], dtype=float)


def _channel(run: Run, key: str) -> Any:
    return _section(run.meta, "rig", "wiring", key)


def _volts_column(run: Run, channel: Any, what: str) -> np.ndarray:
    """The converter channel ``channel``'s recorded volts (``ai_<channel>``)."""
    if isinstance(channel, bool) or not isinstance(channel, int):
        raise BadInput(f"labrig plot: {where(run.path)}: --units volts needs the rig's "
                       f"wiring.{what} in meta.json, got {show(channel)}")
    name = f"ai_{channel}"
    if name not in run.columns:
        raise BadInput(f"labrig plot: {where(run.path)}: --units volts: the recording has "
                       f"no volts column {name!r} (the {what.replace('_', ' ')}'s); draw it "
                       "with --units si")
    return np.asarray(run.columns[name], dtype=float)


def _target_volts(angle_v: np.ndarray, angle: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """The target through the pot's chain: the recording's angle column is the chain's affine
    image of the pot's volts (Eq. 21 inverted with the run's calibration), so a straight-line fit
    of volts on angle recovers that map from the run itself, calibration and null included."""
    ok = np.isfinite(angle_v) & np.isfinite(angle)
    if ok.sum() < 2 or np.ptp(angle[ok]) <= 0:
        return None
    slope, offset = np.polyfit(angle[ok], angle_v[ok], 1)
    return slope * target + offset


def _rows(run: Run, units: str, gauges: Sequence[int]) -> list[_Row]:
    names = _gauge_names(run)
    angle = _column(run, "angle_rad", "the hub angle")
    target = np.asarray(run.columns["target_rad"], dtype=float) if "target_rad" in run else None
    rows: list[_Row] = []
    if units == "si":
        rows.append(_Row("angle", "hub angle (deg)", np.degrees(angle),
                         None if target is None else np.degrees(target)))
        for k in gauges:
            y = _column(run, f"strain_{k}", f"gauge {k}") * 1e6
            rows.append(_Row(f"strain_{k}", f"{_gauge_label(names[k])} strain (µε)", y))
        rows.append(_Row("command", "motor command e_a (V)",
                         _column(run, "command_v", "the motor command")))
        return rows
    pot = _volts_column(run, _channel(run, "pot_channel"), "pot_channel")
    rows.append(_Row("angle", f"hub angle: pot, ai_{_channel(run, 'pot_channel')} (V)", pot,
                     None if target is None else _target_volts(pot, angle, target)))
    channels = _channel(run, "strain_channels")
    for k in gauges:
        ch = channels[k] if isinstance(channels, list) and k < len(channels) else None
        y = _volts_column(run, ch, "strain_channels")
        rows.append(_Row(f"strain_{k}", f"{_gauge_label(names[k])} bridge, ai_{ch} (V)", y))
    if "dac_v" not in run.columns:
        raise BadInput(f"labrig plot: {where(run.path)}: --units volts: the recording has "
                       "no volts column 'dac_v' (the command at the DAC); draw it with --units si")
    rows.append(_Row("command", "command at the DAC (V)", np.asarray(run["dac_v"], dtype=float)))
    return rows


def _markers(run: Run) -> list[_Marker]:
    out: list[_Marker] = []
    t_f = _number(_section(run.meta, "slew", "slew_time_s"))
    if t_f is not None:
        out.append(_Marker("t_f", t_f, "t_f"))
    for ev in run.events:
        t = _number(ev.get("t_s"))
        if t is None:
            continue
        if ev.get("name") == "interlock":
            name = ev["interlock"] if isinstance(ev.get("interlock"), str) else "interlock"
            out.append(_Marker("interlock", t, clip(name, 32)))
        elif ev.get("name") == "stop":
            req = ev.get("request")
            out.append(_Marker("stop", t, "stop" + (f": {clip(req, 24)}"
                                                     if isinstance(req, str) else "")))
        elif ev.get("name") == "safe" and run.meta.get("exit_status") != "ok":
            # A run that ended early: where the command went to 0 V.
            out.append(_Marker("safe", t, "safe (0 V)"))
    return out


def _time(run: Run) -> np.ndarray:
    name = run.meta["time_column"] if isinstance(run.meta.get("time_column"), str) else "t_s"
    return _column(run, name, "the run's time")


def _check_window(runs: Sequence[_Prepared], t_from: float | None,
                  t_to: float | None) -> None:
    for flag, v in (("--from", t_from), ("--to", t_to)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise BadInput(f"labrig plot: {flag} must be a time in seconds >= 0, got {show(v)}")
    if t_from is not None and t_to is not None and t_from >= t_to:
        raise BadInput(f"labrig plot: --from ({t_from:g} s) must be before --to ({t_to:g} s)")
    ends = [float(np.nanmax(p.t)) for p in runs]
    starts = [float(np.nanmin(p.t)) for p in runs]
    if t_from is not None:
        for p, end in zip(runs, ends):
            if t_from >= end:
                raise BadInput(f"labrig plot: --from {t_from:g} s is beyond the run "
                               f"{where(p.run.path)} (it ends at {end:g} s)")
    if t_to is not None:
        if t_to > max(ends) * (1 + 1e-12):
            worst = runs[ends.index(max(ends))]
            raise BadInput(f"labrig plot: --to {t_to:g} s is beyond the run "
                           f"{where(worst.run.path)} (it ends at {max(ends):g} s)")
        for p, start in zip(runs, starts):
            if t_to <= start:
                raise BadInput(f"labrig plot: --to {t_to:g} s is before the run "
                               f"{where(p.run.path)} starts ({start:g} s)")


def _prepare(runs: Sequence[str | os.PathLike[str] | Run], units: str,
             gauges: Sequence[int] | None, titles: Sequence[str] | None) -> list[_Prepared]:
    if units not in UNITS:
        raise BadInput(f"labrig plot: --units must be one of {', '.join(UNITS)}, got {show(units)}")
    if not runs:
        raise BadInput("labrig plot: no run to draw")
    if titles is not None and len(titles) != len(runs):
        raise BadInput(f"labrig plot: {len(titles)} titles for {len(runs)} runs")
    out = []
    for i, path in enumerate(runs):
        run = load_run(path)
        n = _n_gauges(run)
        if gauges is None:
            chosen = [_root_gauge(run)] if n else []     # a recording of the angle alone
        else:
            chosen = list(gauges)
        for k in chosen:
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < n:
                raise BadInput(f"labrig plot: gauge {show(k)}: no column strain_{show(k)} in "
                               f"{where(run.path)} ({_have(n)})")
        title, short = _titles(run)
        if titles is not None:
            # The caller's heading in place of the feedback's; where the run came from stays.
            short = str(titles[i])
            title = "\n".join([short, *title.split("\n")[1:]])
        out.append(_Prepared(run, _name(run), title, short, _time(run),
                             _rows(run, units, [int(k) for k in chosen]), _markers(run)))
    keys = [[r.key for r in p.rows] for p in out]
    if any(k != keys[0] for k in keys):
        # Every column draws the same rows (the panels line up, and an overlay shares them).
        raise BadInput("labrig plot: the runs do not have the same gauges to draw: "
                       + "; ".join(f"{p.name}: {', '.join(k)}" for p, k in zip(out, keys)))
    return out


# --- drawing --------------------------------------------------------------------------------

def _mask(t: np.ndarray, t_from: float | None, t_to: float | None) -> np.ndarray:
    m = np.ones(t.shape, dtype=bool)
    if t_from is not None:
        m &= t >= t_from
    if t_to is not None:
        m &= t <= t_to
    return m


def _draw_markers(ax: Axes, p: _Prepared, run_index: int, color: str | None, top: bool,
                  t_from: float | None, t_to: float | None) -> list[tuple[float, str, str]]:
    """The run's markers as vertical lines in ``ax``; their labels (time, text, colour) for the
    names above the top panel."""
    from matplotlib.lines import Line2D

    labels = []
    lo = max(float(p.t.min()), -math.inf if t_from is None else t_from)
    hi = min(float(p.t.max()), math.inf if t_to is None else t_to)
    for mk in p.markers:
        # Only what the drawn samples reach: a t_f after an early stop is not drawn (the title
        # says the run stopped), nor is anything outside the window.
        if not lo <= mk.t <= hi:
            continue
        style = dict(_MARKER_STYLE[mk.kind])
        if color is not None:
            # On an overlay a marker is in its run's colour; its kind is the line's style.
            style["color"] = color
        # The line axvline draws (x in data, y the axes' height), without its bounds check,
        # which autoscaled the shared axes at every marker (the markers are inside the data).
        line = Line2D([mk.t, mk.t], [0.0, 1.0], transform=ax.get_xaxis_transform(), **style)
        ax.add_line(line)
        line.set_gid(f"run{run_index}:{mk.kind}" + (f":{mk.text}" if mk.kind == "interlock"
                                                      else ""))
        if top:
            labels.append((mk.t, "$t_f$" if mk.kind == "t_f" else mk.text, str(style["color"])))
    return labels


# --- geometry -------------------------------------------------------------------------------
# The layout is computed here, once, from what the figure holds (its rows and columns, the title
# lines, the markers' label lines, the widest tick label), not by matplotlib's constrained
# layout: that measured every text of every axes, and each shared axis's siblings' ticks, on every
# save (issue 17: ~45 % of a figure's CPU). The few texts whose size sets a margin are measured
# once each with the Agg renderer's own metrics, so the margins fit what is drawn. Points
# (1/72 in) throughout.
TICK_PT = 8.0              # the tick labels
LABEL_PT = 9.0             # the axis labels
TITLE_PT = 8.5
MARK_PT = 7.0              # the markers' names above the top panel
LEGEND_PT = 7.0
EDGE_PT = 5.0              # clear paper at the figure's edges
ROW_GAP_PT = 12.0          # between rows (the inner rows' x tick labels are hidden: shared x)
COL_GAP_PT = 14.0          # between columns (the inner columns' y tick labels are hidden)
MARK_TICK_PT, MARK_PAD_PT = 2.0, 1.0      # the markers' names: their gap above the axes
GUESS_LEFT_PT = 72.0       # the left margin the markers' names are first placed for (1 in)


@dataclass
class _TopLabels:
    """The markers' labels of one column, merged, set on lines and aligned (_place_labels)."""

    t: list[float]
    text: list[str]             # with a newline per line the label is raised by
    color: list[str]
    ha: list[str]               # center, or right/left at the axes' ends: inside the column
    height_pt: float            # the tallest label: the band the names take


def _text_pt(fig: Figure, renderer: Any, text: str, size: float) -> tuple[float, float]:
    """A text's width and height in points, laid out as matplotlib will draw it."""
    from matplotlib.text import Text

    box = Text(0, 0, text, fontsize=size)
    box.set_figure(fig)
    bb = box.get_window_extent(renderer)
    return bb.width * 72.0 / fig.dpi, bb.height * 72.0 / fig.dpi


def _fit(fig: Figure, renderer: Any, text: str, size: float, width_pt: float) -> str:
    """``text`` with each line wider than ``width_pt`` wrapped at words to fit it (measured)."""
    import textwrap

    out = []
    for line in text.split("\n"):
        w = _text_pt(fig, renderer, line, size)[0]
        chars = len(line)
        while w > width_pt and chars > 8:
            chars = max(8, min(chars - 1, int(chars * width_pt / w)))
            wrapped = textwrap.fill(line, chars, break_on_hyphens=False)
            w = _text_pt(fig, renderer, wrapped, size)[0]
            if w <= width_pt:
                line = wrapped
        out.append(line)
    return "\n".join(out)


def _tick_labels(axis: Any) -> tuple[list[str], str]:
    """The major tick labels ``axis`` will draw and its offset text, from its locator and
    formatter as matplotlib's Axis._update_ticks runs them (only the ticks inside the view, with
    its relative tolerance), without building a tick."""
    locs = np.asarray(axis.get_majorticklocs(), dtype=float)
    formatter = axis.get_major_formatter()
    labels = formatter.format_ticks(locs)
    lo, hi = sorted(axis.get_view_interval())
    eps = (hi - lo) * 1e-10
    shown = [s for x, s in zip(locs, labels) if lo - eps <= x <= hi + eps and s]
    return shown, formatter.get_offset()


def _merge_labels(labels: list[tuple[float, str, str]],
                  span: float) -> list[tuple[float, str, str]]:
    merged: list[tuple[float, str, str]] = []
    for t, text, color in sorted(labels, key=lambda x: x[0]):
        if merged and abs(t - merged[-1][0]) <= 0.02 * span:
            # Markers at one instant (an interlock and its safe stop) share one label.
            if text not in merged[-1][1]:
                merged[-1] = (merged[-1][0], f"{merged[-1][1]} · {text}", merged[-1][2])
        else:
            merged.append((t, text, color))
    return merged


def _place_labels(fig: Figure, renderer: Any, ax: Axes, width_pt: float,
                  labels: list[tuple[float, str, str]]) -> _TopLabels | None:
    """The markers' names above the top panel, of a panel ``width_pt`` wide: merged,
    each centred on its marker, or ending (starting) at it when centred it would pass the axes'
    right (left) end, and set a line higher when it would overlap one before it."""
    if not labels:
        return None
    lo, hi = ax.get_xlim()
    span = hi - lo
    merged = _merge_labels(labels, span)
    level_end: list[float] = []          # the right edge of the last label on each line
    out = _TopLabels([], [], [], [], 0.0)
    for t, text, color in merged:
        # The label's width in data units, measured, with a point of air on each side.
        w = (_text_pt(fig, renderer, text, MARK_PT)[0] + 2.0) / width_pt * span
        left, ha = t - w / 2, "center"
        if t + w / 2 > hi and t - w >= lo:
            left, ha = t - w, "right"
        elif t - w / 2 < lo and t + w <= hi:
            left, ha = t, "left"
        level = next((k for k, end in enumerate(level_end) if end < left), len(level_end))
        if level == len(level_end):
            level_end.append(left + w)
        else:
            level_end[level] = left + w
        shown = text + "\n" * level
        out.t.append(t)
        out.text.append(shown)
        out.color.append(color)
        out.ha.append(ha)
        out.height_pt = max(out.height_pt, _text_pt(fig, renderer, shown, MARK_PT)[1])
    return out


def _label_markers(ax: Axes, placed: _TopLabels | None, pad_pt: float, column: int) -> None:
    """The markers' names above the top panel, each over its marker (texts in the axes' x and a
    fixed offset above its top, gid ``col<c>:marker``; a secondary axis of ticks cost an axes
    more per column): the geometry makes room for them, and they hide no trace."""
    from matplotlib.transforms import offset_copy

    if placed is None:
        return
    where_ = offset_copy(ax.get_xaxis_transform(), fig=ax.figure, x=0.0,
                         y=MARK_TICK_PT + MARK_PAD_PT + pad_pt, units="points")
    for t, text, color, ha in zip(placed.t, placed.text, placed.color, placed.ha):
        label = ax.text(t, 1.0, text, transform=where_, fontsize=MARK_PT, color=color, ha=ha,
                        va="bottom", clip_on=False)
        label.set_gid(f"col{column}:marker")


def figure(runs: Sequence[str | os.PathLike[str] | Run], *, t_from: float | None = None,
           t_to: float | None = None, units: str = "si", gauges: Sequence[int] | None = None,
           overlay: bool = False, titles: Sequence[str] | None = None) -> Figure:
    """The runs drawn in the paper's layout (module docstring), as a Figure with its Agg canvas.

    ``runs``: run directories (or loaded :class:`labrig.record.Run`); ``t_from``/``t_to``: the
    window in the runs' time (s, armed at 0); ``gauges``: the strain rows, as the recordings'
    gauge indices (``strain_<k>``; default the root gauge); ``titles``: one heading per run, in
    place of its feedback (the lines of rig, law, date and run name stay), and on an overlay the
    legend's names. Bad input of any kind (a missing or torn run, a window beyond a run, a column a
    recording lacks) raises BadInput, one line.
    """
    return _build(runs, t_from=t_from, t_to=t_to, units=units, gauges=gauges, overlay=overlay,
                  titles=titles)[0]


def _build(runs: Sequence[str | os.PathLike[str] | Run], *, t_from: float | None,
           t_to: float | None, units: str, gauges: Sequence[int] | None, overlay: bool,
           titles: Sequence[str] | None) -> tuple[Figure, list[str]]:
    """The figure and its panels' names."""
    import textwrap

    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    prepared = _prepare(runs, units, gauges, titles)
    _check_window(prepared, t_from, t_to)
    n_rows = len(prepared[0].rows)
    n_cols = 1 if overlay else len(prepared)
    width = 6.4 if overlay else max(4.6 * n_cols, 5.0)
    height = 1.0 + 2.0 * n_rows
    fig = Figure(figsize=(width, height), dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(n_rows, n_cols, sharex="col", sharey="row" if n_cols > 1 else False,
                        squeeze=False)
    colors = [f"C{i % 10}" for i in range(len(prepared))]
    top_labels: list[list[tuple[float, str, str]]] = [[] for _ in range(n_cols)]
    # A row's label said once, at the left, when every column's is the same (the axes share y).
    same_labels = [len({p.rows[r].label for p in prepared}) == 1 for r in range(n_rows)]
    col_titles: list[str | None] = [None] * n_cols
    for i, p in enumerate(prepared):
        c = 0 if overlay else i
        m = _mask(p.t, t_from, t_to)
        t = p.t[m]
        for r, row in enumerate(p.rows):
            ax = axes[r][c]
            ax.set_gid(f"col{c}:{row.key}")
            color = colors[i] if overlay else "C0"
            label = p.short if overlay else ("angle" if row.key == "angle" else None)
            (line,) = ax.plot(t, row.y[m], color=color, linewidth=1.0, label=label)
            line.set_gid(f"run{i}:{row.key}")
            if row.target is not None:
                (tl,) = ax.plot(t, row.target[m], color=color if overlay else "0.2",
                                linestyle=(0, (4, 2)), linewidth=0.9, alpha=0.8,
                                label=None if overlay else "target")
                tl.set_gid(f"run{i}:target")
            labels = _draw_markers(ax, p, i, colors[i] if overlay else None, r == 0, t_from,
                                   t_to)
            if r == 0:
                top_labels[c].extend(labels)
            if c == 0 or not same_labels[r]:
                ax.set_ylabel(row.label, fontsize=LABEL_PT)
            ax.tick_params(labelsize=TICK_PT)
            ax.grid(True, linewidth=0.4, alpha=0.5)
            if r == n_rows - 1:
                ax.set_xlabel("time (s)", fontsize=LABEL_PT)
        if not overlay:
            col_titles[c] = p.title
            if p.rows[0].target is not None:
                axes[0][c].legend(fontsize=LEGEND_PT, loc="lower right")
    if t_from is not None or t_to is not None:
        lo = t_from if t_from is not None else min(float(p.t.min()) for p in prepared)
        hi = t_to if t_to is not None else max(float(p.t.max()) for p in prepared)
        for row_axes in axes:
            for ax in row_axes:
                ax.set_xlim(lo, hi)
    fig_w, fig_h = width * 72.0, height * 72.0
    renderer = canvas.get_renderer()
    legend_pt = 0.0
    if overlay:
        text = ("overlay of " + ", ".join(p.name for p in prepared) if len(prepared) <= 3
                else f"overlay of {len(prepared)} runs")
        # Wrapped here at a width its characters cannot pass (DejaVu Sans's widest common
        # glyphs, ~0.65 em), so the margin above is the height of the lines drawn.
        col_titles[0] = textwrap.fill(text, max(20, int((fig_w - 2 * EDGE_PT)
                                                        / (0.65 * TITLE_PT))),
                                      break_long_words=True, break_on_hyphens=False)
        # The runs' legend, below the panels: a legend inside would hide the traces.
        handles = [ax_line for ax_line in axes[0][0].get_lines()
                   if ax_line.get_gid() and ax_line.get_gid().endswith(":angle")]
        names = [p.short for p in prepared]
        if titles is None and len(set(names)) < len(names):
            names = [f"{p.short} · {p.name}" for p in prepared]      # runs alike: by name
        legend = fig.legend(handles=handles, labels=names, loc="lower center",
                            bbox_to_anchor=(0.5, EDGE_PT / fig_h), fontsize=LEGEND_PT, ncols=1)
        legend_pt = legend.get_window_extent(renderer).height * 72.0 / fig.dpi + EDGE_PT

    rc = mpl.rcParams
    x_tick = rc["xtick.major.size"] + rc["xtick.major.pad"]
    y_tick = rc["ytick.major.size"] + rc["ytick.major.pad"]
    label_pad = rc["axes.labelpad"]
    digits_w, digits_h = _text_pt(fig, renderer, "0123456789.−", TICK_PT)
    label_h = _text_pt(fig, renderer, "time (s)µεℓ", LABEL_PT)[1]
    # A title wider than a column's pitch is wrapped to it (a caller's long heading): titles
    # meet no neighbour and leave the canvas on no side.
    pitch = (fig_w - 2 * EDGE_PT) / n_cols - 6.0
    col_titles = [_fit(fig, renderer, s, TITLE_PT, pitch) if s else s for s in col_titles]
    title_sizes = [_text_pt(fig, renderer, s, TITLE_PT) for s in col_titles if s]
    title_w = max((w for w, _ in title_sizes), default=0.0)
    title_h = max((h for _, h in title_sizes), default=0.0)
    # Inner columns carry a y label of their own where a row's labels differ between columns.
    col_gap = COL_GAP_PT + (0.0 if all(same_labels) else rc["ytick.major.size"] + label_pad
                            + label_h)
    tick_right = EDGE_PT + digits_w / 12 * 2     # the last x tick label's half, past the axes

    def across(left: float) -> tuple[float, float, float]:
        """The right margin, the columns' gap and the panels' width for a left margin: the gap
        the least, or wider where titles wider than their panels would meet their neighbours'
        (each centred on its panel, two halves of the excess plus air: g >= title_w + 6 -
        panel_w); the right margin room for the last title's half excess. Each widening
        narrows the panels, so they are solved together (the excess converges by halves)."""
        right = tick_right
        for _ in range(12):
            avail = fig_w - left - right
            gap = max(col_gap, n_cols * (title_w + 6.0) - avail) if n_cols > 1 else col_gap
            panel_w = (avail - (n_cols - 1) * gap) / n_cols
            need = max(tick_right, EDGE_PT + (title_w - panel_w) / 2 + 1.0)
            if need <= right:
                break
            right = need
        return right, gap, panel_w

    def apply(left: float, top: float, bottom: float, row_gap: float) -> tuple[float, float]:
        """The grid set from its margins; the panels' width and height."""
        right, gap, panel_w = across(left)
        panel_h = (fig_h - top - bottom - (n_rows - 1) * row_gap) / n_rows
        if panel_w < 36 or panel_h < 36:
            raise BadInput(f"labrig plot: the figure has no room for its {n_rows}x{n_cols} "
                           "panels (titles or labels too long)")
        fig.subplots_adjust(left=left / fig_w, right=1 - right / fig_w, top=1 - top / fig_h,
                            bottom=bottom / fig_h, wspace=gap / panel_w,
                            hspace=row_gap / panel_h)
        return panel_w, panel_h

    # 1. The markers' labels, placed on panels as narrow as the widest y tick labels could make
    #    them (a left margin of GUESS_LEFT_PT: wider panels only part the labels further).
    guess_left = GUESS_LEFT_PT
    panel_w = across(guess_left)[2]
    placed = [_place_labels(fig, renderer, axes[0][c], panel_w, top_labels[c])
              for c in range(n_cols)]
    band = max((pl.height_pt + MARK_TICK_PT + MARK_PAD_PT for pl in placed if pl), default=0.0)
    # 2. The rows: the title, the markers' band and the x labels set the margins; then the
    #    y axes' ticks (their count depends on the panels' height) and any offset texts.
    bottom = EDGE_PT + x_tick + digits_h + label_pad + label_h + legend_pt
    top = EDGE_PT + title_h + rc["axes.titlepad"] + band
    apply(guess_left, top, bottom, ROW_GAP_PT)
    shown_cols = range(n_cols) if n_cols == 1 else range(1)      # shared y: the left ones

    def y_ticks() -> tuple[float, float]:
        """The widest y tick label drawn at the left, and the height an offset text takes."""
        tick_w, y_offset = 0.0, 0.0
        for r in range(n_rows):
            for c in shown_cols:
                labels, offset = _tick_labels(axes[r][c].yaxis)
                tick_w = max([tick_w] + [_text_pt(fig, renderer, s, TICK_PT)[0] for s in labels])
                if offset:
                    y_offset = max(y_offset, _text_pt(fig, renderer, offset, TICK_PT)[1] + 2.0)
        return tick_w, y_offset

    tick_w, y_offset = y_ticks()
    x_offset = max((_text_pt(fig, renderer, off, TICK_PT)[1] + 2.0
                    for off in (_tick_labels(axes[-1][c].xaxis)[1] for c in range(n_cols))
                    if off), default=0.0)
    left = EDGE_PT + label_h + label_pad + y_tick + tick_w
    top += y_offset
    bottom += x_offset
    panel_w, panel_h = apply(left, top, bottom, ROW_GAP_PT + y_offset)
    if left > guess_left:
        # Tick labels wider than the guess: the panels are narrower than the markers' names
        # were placed on; placed again on them, with the rows' margins and ticks again.
        placed = [_place_labels(fig, renderer, axes[0][c], panel_w, top_labels[c])
                  for c in range(n_cols)]
        grown = max((pl.height_pt + MARK_TICK_PT + MARK_PAD_PT for pl in placed if pl),
                    default=0.0)
        top += max(0.0, grown - band)
        band = max(band, grown)
        apply(left, top, bottom, ROW_GAP_PT + y_offset)
        tick_w = max(tick_w, y_ticks()[0])
        left = EDGE_PT + label_h + label_pad + y_tick + tick_w
        panel_w, panel_h = apply(left, top, bottom, ROW_GAP_PT + y_offset)
    for r in range(n_rows):
        for c in range(n_cols):
            ax = axes[r][c]
            # The labels' places set, not measured from the tick labels at each draw.
            shown = tick_w if c in shown_cols else 0.0
            ax.yaxis.set_label_coords(-(shown + y_tick + label_pad) / panel_w, 0.5)
            if r == n_rows - 1:
                ax.xaxis.set_label_coords(0.5, -(x_tick + digits_h + label_pad) / panel_h)
    for c in range(n_cols):
        _label_markers(axes[0][c], placed[c], y_offset, c)
        if col_titles[c]:
            axes[0][c].set_title(col_titles[c], fontsize=TITLE_PT, y=1.0, va="bottom",
                                 pad=rc["axes.titlepad"] + band + y_offset)
    return fig, _panels(prepared, overlay)


def _panels(prepared: Sequence[_Prepared], overlay: bool) -> list[str]:
    if overlay:
        return [f"overlay: {row.label}" for row in prepared[0].rows]
    return [f"{p.name}: {row.label}" for p in prepared for row in p.rows]


def out_format(out: Path) -> str:
    fmt = FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise BadInput(f"labrig plot: --out {where(out)}: the file's extension must be "
                       f"{', '.join(FORMATS)}, got {show(out.suffix or 'none')}")
    return fmt


def draw(runs: Sequence[str | os.PathLike[str] | Run], out: Path, *, t_from: float | None = None,
         t_to: float | None = None, units: str = "si", gauges: Sequence[int] | None = None,
         overlay: bool = False, titles: Sequence[str] | None = None) -> PlotResult:
    """:func:`figure` written to ``out`` (PNG, SVG or PDF by its extension), atomically: a file
    that exists is a whole picture."""
    import matplotlib

    out = Path(out)
    fmt = out_format(out)
    if not out.parent.is_dir():
        raise BadInput(f"labrig plot: --out {where(out)}: no such directory "
                       f"{where(out.parent)}")
    fig, panels = _build(runs, t_from=t_from, t_to=t_to, units=units, gauges=gauges,
                         overlay=overlay, titles=titles)
    # No creation date in the file, and SVG's element ids from a fixed salt (a fresh uuid each
    # save otherwise): the same runs give the same bytes in every format.
    metadata: dict[str, Any] = {"png": {}, "svg": {"Date": None}, "pdf": {"CreationDate": None}}
    # PNG at zlib level 1: ~12 % larger than PIL's default 6, at under half its encoding CPU
    # (~0.1 s of a 3-column figure's ~0.5 s; docs/benchmarks.md).
    extra: dict[str, Any] = {"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        with matplotlib.rc_context({"svg.hashsalt": "labrig"}):
            fig.savefig(tmp, format=fmt, metadata=metadata[fmt], **extra)
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise BadInput(f"labrig plot: {where(out)}: cannot be written "
                       f"({exc.strerror or type(exc).__name__})") from None
    paths = [r.path if isinstance(r, Run) else Path(r) for r in runs]
    return PlotResult(path=out, panels=panels,
                      format=fmt, units=units, runs=paths, t_from=t_from, t_to=t_to)
