"""A sweep's pictures, PNG in its directory (matplotlib, Agg: no display).

``hist-<law>.png``: per law, histograms of the residual vibration (root strain RMS over the run's
last second) and of the final error. ``figures-vs-parameters.png``: each shown figure against
each drawn parameter, every law in its colour. Only the runs that gave a figure are drawn.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["available", "plot"]

# (column, axis label, scale)
_SHOWN = (("final_error_deg", "final error (°)", 1.0),
          ("overshoot_deg", "overshoot (°)", 1.0),
          ("residual_rms_root_strain", "residual root strain RMS (µε)", 1e6),
          ("mode1_damping_percent", "first-mode damping (%)", 1.0))


def available() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _finite(rows: list[dict], key: str, scale: float) -> list[float]:
    return [r[key] * scale for r in rows
            if r[key] is not None and math.isfinite(r[key]) and not r["error"]]


def plot(rows: list[dict], laws: list[str], parameters: list[str], out: Path) -> list[Path]:
    """The PNGs of ``rows`` (``parameters``: the rows' parameter columns) under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    for law in laws:
        mine = [r for r in rows if r["law"] == law]
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
        for ax, (key, label, scale) in zip(axes, (_SHOWN[2], _SHOWN[0])):
            values = _finite(mine, key, scale)
            if values:
                ax.hist(values, bins=min(30, max(5, len(values) // 4)), color="tab:blue")
            ax.set_xlabel(label)
            ax.set_ylabel("runs")
        fig.suptitle(f"{law}: {len(mine)} runs")
        path = out / f"hist-{law}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        made.append(path)
    if parameters:
        n_f, n_p = len(_SHOWN), len(parameters)
        fig, axes = plt.subplots(n_f, n_p, figsize=(2.6 * n_p + 1, 2.2 * n_f + 0.6),
                                 squeeze=False, constrained_layout=True)
        for i, (key, label, scale) in enumerate(_SHOWN):
            for j, param in enumerate(parameters):
                ax = axes[i][j]
                for k, law in enumerate(laws):
                    pts = [(r[param], r[key] * scale) for r in rows
                           if r["law"] == law and not r["error"] and r[key] is not None
                           and math.isfinite(r[key])]
                    if pts:
                        xs, ys = zip(*pts)
                        ax.scatter(xs, ys, s=6, color=f"C{k}", label=law)
                if i == n_f - 1:
                    ax.set_xlabel(param, fontsize=8)
                if j == 0:
                    ax.set_ylabel(label, fontsize=8)
                ax.tick_params(labelsize=7)
        axes[0][0].legend(fontsize=7, markerscale=2)
        path = out / "figures-vs-parameters.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        made.append(path)
    return made
