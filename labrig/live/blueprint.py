"""The live view's default layout in the viewer (a rerun blueprint)."""

from __future__ import annotations


def blueprint(n_gauges: int = 3):
    """The default layout: angle, strains, command | beam, timing, limits and status, events."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/angle", name="Hub angle (rad)"),
                rrb.TimeSeriesView(origin="/strain", name="Strain"),
                rrb.TimeSeriesView(origin="/command", name="Command"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/beam", name="Beam (m)"),
                rrb.TimeSeriesView(origin="/timing", name="Loop timing (µs)"),
                rrb.TimeSeriesView(origin="/", contents=["/limits/**", "/status/**"],
                                   name="Limits and status"),
                rrb.TextLogView(origin="/events", name="Events"),
            ),
        ),
        collapse_panels=True,
    )
