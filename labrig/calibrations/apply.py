"""Putting a calibration into a rig's sensors."""

from __future__ import annotations

import dataclasses
from typing import Any

from labrig.errors import BadInput


def apply_calibration(rig: Any, cal: dict) -> None:
    """Put a calibration (a ``check``-ed mapping, as ``load_calibration`` returns) into the rig's
    pot and gauges: c_p and the pot's zero (the fit's e_0), c_s and the zero offset of each
    gauge."""
    r = cal["result"]
    chain = rig.cfg.signal_chain
    c_s, offsets = list(r["c_s"]), list(r["offsets_v"])
    if len(c_s) != len(rig.gauges) or len(offsets) != 1 + len(rig.gauges):
        raise BadInput(f"calibration {cal.get('file', '')}: does not match the rig's "
                       f"{len(rig.gauges)} gauges")
    from drivers.sensors import PotBridge

    pot = rig.pot
    pot_zero = float(r.get("pot_e0_v", offsets[0]))
    rig.pot = PotBridge.from_adc_cp(channel=dataclasses.replace(pot.channel, offset_v=pot_zero),
                                    c_p=float(r["c_p"]) * chain.machine_unit,
                                    theta_null=pot.theta_null, rail_fraction=pot.rail_fraction)
    rig.gauges = [dataclasses.replace(g, c_s=float(c),
                                      channel=dataclasses.replace(g.channel, offset_v=float(o)))
                  for g, c, o in zip(rig.gauges, c_s, offsets[1:])]
