"""Rig files for tests that run a slew in real time to test something other than its watchdogs.

A shipped rig's wiring.loop_watchdog (20 ms) stops a run at any longer stall, and its
wiring.max_sample_age (20 ms) at any older sample, as they must on a rig;
a test machine that is busy with other tests (or other processes) stalls that long now and then.
Those tests run the same rig with the host's and the simulated device's watchdogs loosened — the
in-process simulated rig's device watchdog counts its own (simulated) time, so it is not loosened
in effect; the tests of the watchdogs themselves use the shipped values.
"""

from __future__ import annotations

from pathlib import Path

from labrig import config

LOOSE_WIRING = {"watchdog": 2.0, "loop_watchdog": 1.0, "max_sample_age": 1.0}
# A CAN node's SYNC window is a watchdog too: a SYNC whose TPDOs a stalled machine delivers late
# is a lost sample, which ends a run or a calibration. Below the loop's read timeout (50 ms), so
# that a SYNC the node misses is still a lost sample, not a read that timed out.
LOOSE_CAN = {"sync_window": 0.04}


def loose(cfg):
    """``cfg`` with the host's loop watchdog (and the device's, and the CAN SYNC window)
    loosened."""
    return cfg.replace(wiring=LOOSE_WIRING, can=LOOSE_CAN)


def loose_rig_file(tmp_path: Path, name: str = "steel-beam") -> Path:
    """A copy of shipped rig ``name`` with the watchdogs loosened, as a rig file in ``tmp_path``
    (created if needed)."""
    text = (config.RIGS_DIR / f"{name}.yaml").read_text(encoding="utf-8")
    for section in ("wiring", "can"):
        assert f"\n{section}:" not in text, (f"the shipped rig has a {section} section: merge "
                                             "into it instead")
    text += "wiring:\n" + "".join(f"  {k}: {v}\n" for k, v in LOOSE_WIRING.items())
    text += "can:\n" + "".join(f"  {k}: {v}\n" for k, v in LOOSE_CAN.items())
    Path(tmp_path).mkdir(parents=True, exist_ok=True)
    path = Path(tmp_path) / f"{name}.yaml"
    path.write_text(text, encoding="utf-8")
    return path
