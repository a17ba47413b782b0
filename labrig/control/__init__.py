"""Optimal terminal controller design (Eqs. 27–43).

The Riccati design and output gains, the time-varying schedule and the modal tables.
"""

from labrig.control.design import FEEDBACK_CHOICES, Design, design, feedback_mask
from labrig.control.modes import Mode, match_modes, modal_table
from labrig.control.terminal import GainSchedule, schedule, terminal_terms

__all__ = ["FEEDBACK_CHOICES", "Design", "design", "feedback_mask",
           "Mode", "match_modes", "modal_table",
           "GainSchedule", "schedule", "terminal_terms"]
