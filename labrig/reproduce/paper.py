"""The paper's own numbers, typed in once: Tables 2–5 of "A Slewing Control Experiment for Flexible
Structures" (J. Guidance, Control, and Dynamics, 1986), in the paper's units.

Each constant names the table it is copied from. Table 3's gains are on the measurements e in the
analog computer's machine units (e_a = g·e, Eq. 43); Tables 4–5 give the closed-loop modes as
(frequency Hz, damping %), "analysis" being the paper's model closed with Table 3's gains and
"experiment" the modes its ERA identified on the laboratory records (no third mode identified).
The rig files' ``paper:`` sections hold some of the same numbers for the commands that compare
with them; a test checks the two agree.
"""

from __future__ import annotations

from typing import Final

__all__ = ["TABLE2", "TABLE3", "TABLE3_TORQUE_SHAPING", "TABLE4", "TABLE5", "Mode"]

Mode = tuple[float, float]          # (frequency Hz, damping %)

# Table 2, "Weighting matrices for sample maneuvers": Q = diag(...) × 1e-6 on (e, ė), R.
TABLE2: Final = {
    "steel-beam": {"Q": (1e8, 1e2, 1, 1, 1, 1, 1, 1), "Q_scale": 1e-6, "R": 2.718e3},
    "solar-panel": {"Q": (1e7, 1e6, 1, 1, 1, 1, 1, 1), "Q_scale": 1e-6, "R": 34.7},
    "solar-panel (critically damped)": {"Q": (1e5, 1e4, 1, 1, 1, 1, 1, 1), "Q_scale": 1e-6,
                                        "R": 34.7},
}

# Table 3, "Controller design gains": e_a = g_ss1 e_1 + g_ss2 e_2 + g_ss3 e_3 + g_ss4 e_4
# (e_1 the angle, e_2..e_4 the root, 0.22 ℓ and mid-span strains).
TABLE3: Final = {
    "steel-beam": (-14.82, 185.20, 44.99, -25.43),
    "solar-panel": (-43.48, 64.89, 117.70, 0.55),
    "solar-panel (critically damped)": (-4.35, 27.22, 39.96, 8.06),
}
TABLE3_TORQUE_SHAPING: Final = -6.5     # Table 3: "Torque shaping constant = -6.5" (Fig. 7), 1/s

# Table 4, "Steel beam results comparison"; Table 5, "Solar panel results comparison" (the cases
# of Fig. 5). Keys: feedback ("angle": angle only; "all": angle & strains), then "analysis" or
# "experiment", each a tuple of modes (frequency Hz, damping %) from mode 1 up.
TABLE4: Final = {
    "angle": {"analysis": ((0.67, 0.0), (4.23, 0.0), (11.8, 0.0)),
              "experiment": ((0.61, 2.61), (4.18, 1.05))},
    "all": {"analysis": ((0.59, 6.40), (4.14, 5.89), (11.8, 2.27)),
            "experiment": ((0.55, 17.5), (3.93, 2.98))},
}
TABLE5: Final = {
    "angle": {"analysis": ((0.33, 0.52), (2.10, 2.05), (6.02, 1.83)),
              "experiment": ((0.32, 4.44), (2.75, 5.25))},
    "all": {"analysis": ((0.30, 1.32), (2.05, 2.90), (6.00, 1.76)),
            "experiment": ((0.25, 15.57), (2.19, 1.97))},
}
