"""The paper's cases (Figs. 4–7) and labrig's own laws beside them, each one virtual slew.

A ``Case`` is what ``labrig slew --virtual`` would be asked: the rig, the target and t_f, the
feedback, the gains (the names of ``LawOptions.gains``: ``paper`` Table 3, ``paper-critical``
Table 3's critically damped row, ``design`` the rig file's shipped default law, ``table2`` labrig's
Eq. 43 design with Table 2's weights), the time-varying law or torque shaping, and the run's
length (10 s: ERA needs the free decay after t_f). A ``Group`` is one figure of the report: its
cases side by side, one column each, as the paper's figures put the feedback across the top, and
what the paper's figure shows, in words.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from labrig.errors import BadInput

__all__ = ["CASES", "GROUPS", "Case", "Group", "select", "with_overrides"]

DURATION_S = 10.0


@dataclass(frozen=True)
class Case:
    name: str
    group: str                  # the Group it is drawn in
    rig: str                    # a shipped rig's name or a rig file's path
    target_deg: float
    slew_time: float            # t_f, s
    feedback: str               # angle | angle+root | all
    gains: str                  # LawOptions.gains
    time_varying: bool = False
    torque_shaping: bool = False
    duration: float = DURATION_S
    # dotted rig-file keys → values, set on the rig file's data after the reading's (a test's
    # changed physics: e.g. the strain gains zeroed)
    overrides: tuple[tuple[str, Any], ...] = ()
    paper: bool = True          # one of the paper's figures: run under every reading

    @property
    def law(self) -> str:
        """The law in a few words: 'paper gains, all', 'design, all, time-varying'."""
        words = {"paper": "Table 3 gains", "paper-critical": "Table 3 critically damped gains",
                 "design": "labrig default law", "table2": "labrig Eq. 43, Table 2 weights"}
        text = f"{words.get(self.gains, self.gains)}, feedback {self.feedback}"
        if self.time_varying:
            text += ", time-varying"
        if self.torque_shaping:
            text += ", torque shaping"
        return text


@dataclass(frozen=True)
class Group:
    name: str
    title: str
    paper_shows: str            # what the paper's figure shows, in words (markdown)
    cases: tuple[str, ...] = field(default=())


_STEEL = dict(rig="steel-beam", target_deg=45.0, slew_time=1.5)
_PANEL = dict(rig="solar-panel", target_deg=30.0, slew_time=3.5)
_PANEL_SLOW = dict(rig="solar-panel", target_deg=30.0, slew_time=4.5)

CASES: tuple[Case, ...] = (
    Case("fig4-angle", "fig4", feedback="angle", gains="paper", **_STEEL),
    Case("fig4-root", "fig4", feedback="angle+root", gains="paper", **_STEEL),
    Case("fig4-all", "fig4", feedback="all", gains="paper", **_STEEL),
    Case("fig5-angle", "fig5", feedback="angle", gains="paper", **_PANEL),
    Case("fig5-root", "fig5", feedback="angle+root", gains="paper", **_PANEL),
    Case("fig5-all", "fig5", feedback="all", gains="paper", **_PANEL),
    Case("fig6-angle", "fig6", feedback="angle", gains="paper-critical", **_PANEL_SLOW),
    Case("fig6-all", "fig6", feedback="all", gains="paper-critical", **_PANEL_SLOW),
    Case("fig7-angle", "fig7", feedback="angle", gains="paper", torque_shaping=True, **_PANEL),
    Case("fig7-all", "fig7", feedback="all", gains="paper", torque_shaping=True, **_PANEL),
    Case("steel-design-angle", "steel-labrig", feedback="angle", gains="design", paper=False,
         **_STEEL),
    Case("steel-design-all", "steel-labrig", feedback="all", gains="design", paper=False,
         **_STEEL),
    Case("steel-table2-all", "steel-labrig", feedback="all", gains="table2", paper=False,
         **_STEEL),
    Case("steel-tv-all", "steel-labrig", feedback="all", gains="design", time_varying=True,
         paper=False, **_STEEL),
    Case("panel-design-angle", "panel-labrig", feedback="angle", gains="design", paper=False,
         **_PANEL),
    Case("panel-design-all", "panel-labrig", feedback="all", gains="design", paper=False,
         **_PANEL),
    Case("panel-table2-all", "panel-labrig", feedback="all", gains="table2", paper=False,
         **_PANEL),
    Case("panel-tv-all", "panel-labrig", feedback="all", gains="design", time_varying=True,
         paper=False, **_PANEL),
    Case("panel-shaping-all", "panel-labrig", feedback="all", gains="design",
         torque_shaping=True, paper=False, **_PANEL),
)

GROUPS: tuple[Group, ...] = (
    Group("fig4", "Fig. 4: steel beam, 45° in 1.5 s (Table 3 gains)",
          "Feedback across the top: the angle alone, the angle and the root strain, the angle and "
          "all three strains. With the angle alone the 45° slew ends with **no overshoot** of the "
          "root angle but **a lot of residual beam motion** in the strain (the beam does not "
          "drive the geared motor back). With the root strain **some overshoot** appears but the "
          "**residual motion is substantially reduced**; with all three strains the **maximum "
          "peak strain is reduced slightly more**."),
    Group("fig5", "Fig. 5: solar panel, 30° in 3.5 s (Table 3 gains)",
          "With the angle alone the angle **overshoots**, unlike the steel beam's (the panel's "
          "kinetic energy overcomes the gear train), and the **control torque looks like a square "
          "signal**: gear backlash lets the panel oscillate about a nominal position with no "
          "apparent change of the root angle. **Strain feedback improves the transient response** "
          "and gives a **less irregular control signal**."),
    Group("fig6", "Fig. 6: solar panel, 30° in 4.5 s, critically damped (Table 3's third row)",
          "Gains chosen on the model to approximate a **critically damped** loop; the slew is "
          "slower (4.5 s) because no faster solution stays critically damped. **Some overshoot** "
          "remains (model and actuator uncertainties) but the **overall response is better than "
          "in any other case**; strain feedback lowers the peak strain further."),
    Group("fig7", "Fig. 7: solar panel, 30° in 3.5 s, torque shaping (Table 3 gains, −6.5 1/s)",
          "Case 2's gains with the torque-shaping constant −6.5: the command is a first-order "
          "state, a low-pass filter on the feedback. **Tremendously improved over case 2** "
          "(Fig. 5): a smoother command and **very small residual vibration**; strain "
          "information lowers the peak strain **slightly**. As good as the critically damped "
          "case, and faster."),
    Group("steel-labrig", "labrig's own laws: steel beam, 45° in 1.5 s",
          "Not in the paper: labrig's shipped default law (angle alone, all strains), labrig's "
          "Eq. 43 design with Table 2's weights, and the time-varying law of Eqs. 40–41 on the "
          "default law. The paper: at this slew rate the time-varying feedback \"does not "
          "significantly improve performance\"."),
    Group("panel-labrig", "labrig's own laws: solar panel, 30° in 3.5 s",
          "Not in the paper: labrig's shipped default law (angle alone, all strains), labrig's "
          "Eq. 43 design with Table 2's weights, the time-varying law, and torque shaping on "
          "labrig's own design (the command state designed by LQR, not Table 3's gains)."),
)
_GROUPS = {g.name: g for g in GROUPS}
GROUPS = tuple(replace(g, cases=tuple(c.name for c in CASES if c.group == g.name))
               for g in GROUPS)
assert all(c.group in _GROUPS for c in CASES)


def select(names: str | None, cases: Sequence[Case] = CASES) -> tuple[Case, ...]:
    """The cases of ``--cases`` (comma separated case or figure names: 'fig4,panel-design-all'),
    in the order of ``cases``; None: all. An unknown name is bad input naming it."""
    if names is None:
        return tuple(cases)
    by_group: dict[str, list[str]] = {}
    for c in cases:
        by_group.setdefault(c.group, []).append(c.name)
    wanted: set[str] = set()
    for raw in names.split(","):
        name = raw.strip()
        if name in by_group:
            wanted.update(by_group[name])
        elif any(c.name == name for c in cases):
            wanted.add(name)
        else:
            known = ", ".join([*by_group, *(c.name for c in cases)])
            raise BadInput(f"labrig reproduce: --cases: no case or figure {name[:60]!r} "
                           f"(known: {known})")
    return tuple(c for c in cases if c.name in wanted)


def with_overrides(case: Case, **overrides: Any) -> Case:
    """``case`` with rig-file values set at dotted keys (``**{"paper.gains": [...]}``)."""
    return replace(case, overrides=(*case.overrides, *overrides.items()))
