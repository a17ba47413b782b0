"""A degenerate design is the rig file's fault, said in one line (ConfigError, exit 2), not a
traceback.

The rig file's bounds (labrig.config) keep each number sane on its own. Some combinations inside
them still leave the design without a usable answer: the Riccati equation (Eq. 31) has no
stabilising solution when a flexible mode is undamped and the weights do not see it, or when the
weights, the motor's poles and the beam's span more decades than double precision holds; the gains
of Eq. 42 need Ĉ (Eq. 26) invertible; the terminal schedule (Eqs. 36–41) exponentiates the closed
loop over one step, which overflows when its fastest pole is far beyond the step. Each numerical
step of the design runs inside :func:`numerics` (a LinAlgError, a solver's ValueError or an
overflow becomes a :class:`DegenerateDesign` naming the rig file and what failed) and its result is
checked by :func:`check_finite` (NaN or inf from a step that did not raise). Floating-point
warnings are silenced inside: the result is checked instead, and a warning on stderr would break
the one-line promise.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from labrig.errors import ConfigError, clip

WEIGHTS_HINT = ("controller.Q, R and weight_scale are out of proportion with the plant "
                "(the motor and beam constants)")


class DegenerateDesign(ConfigError):
    """The design of Eqs. 27–43 has no usable result for this rig file (one line, exit 2)."""


@contextmanager
def numerics(source: str, key: str, what: str, hint: str = WEIGHTS_HINT) -> Iterator[None]:
    """Run one numerical step of the design on the rig file ``source``; its failure is a
    DegenerateDesign reading ``<source>: <key> <what> (<the error>): <hint>``."""
    with np.errstate(all="ignore"):
        try:
            yield
        except DegenerateDesign:
            raise
        except (np.linalg.LinAlgError, ValueError, FloatingPointError, OverflowError,
                ZeroDivisionError) as exc:
            error = f"{exc.__class__.__name__}: {clip(str(exc), 80)}"
            raise DegenerateDesign(source, key, f"{what} ({error}): {hint}",
                                   show_value=False) from None


def check_finite(source: str, key: str, what: str, *arrays: np.ndarray,
                 hint: str = WEIGHTS_HINT) -> None:
    """DegenerateDesign unless every entry of ``arrays`` is finite."""
    for a in arrays:
        if not np.all(np.isfinite(np.asarray(a, dtype=float))):
            raise DegenerateDesign(source, key, f"{what} (not finite): {hint}", show_value=False)
