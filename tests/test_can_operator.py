"""Calibrating a CAN node by hand: the operator's prompts, the node kept fed and safe while a
person takes longer than its consumer heartbeat at every prompt, and the result recorded with its
backend — the CAN twin of tests/test_calibrate_link.py's person at the prompts.

The node is the emulated CiA 401 node on python-can's virtual bus in this process; the "person"
puts it at each prompted point through its fixture over SDO (as a person turns the hub and hangs
the weight) and pauses. Independent truth: the simulated rig's true c_p and c_s, and the node's
own record of every consumer-heartbeat timeout (there must be none).
"""

from __future__ import annotations

import time
import uuid

import can
import pytest

import calibration as C
from labrig import calibrations as cc
from labrig import config
from labrig.commands import calibrate as calibrate_cmd
from labrig.rig import build_rig
from labrig.sim import RigSim
from labrig.sim.can_node import CanOpenNode

# The node's consumer heartbeat (wiring.watchdog) well below every pause: without the hold that
# keeps the host's heartbeat and zero RPDOs going, each pause would put the node fail-safe.
WIRING = {"watchdog": 0.25, "loop_watchdog": 0.2, "max_sample_age": 0.2}
# A loaded test machine delivers a SYNC's TPDOs late now and then: a lost sample would end the
# calibration, which is not what this test is about (the window stays below the loop watchdog).
CAN = {"sync_window": 0.15}
QUICK = {"zero_samples": 100, "settle_samples": 5, "strain_steps": 1}
PAUSE, LONG, LONG_AT = 0.3, 2.0, 9


class Hands(C.OperatorSetter):
    point: C.Point | None = None

    def set(self, point):
        self.point = point
        super().set(point)


class Person:
    def __init__(self, rig) -> None:
        self.rig, self.hands, self.prompts = rig, None, 0

    def __call__(self, text: str) -> str:
        if text.startswith("set "):
            p = self.hands.point
            self.rig.daq.fixture(p.kind, p.value, p.direction)
        time.sleep(LONG if self.prompts == LONG_AT else PAUSE)
        self.prompts += 1
        return ""


@pytest.fixture
def node_and_rig(no_python_can_config):
    base = config.load("steel-beam")
    cfg = base.replace(wiring=WIRING, can=CAN, calibration=QUICK,
                       sim={**base.sim, "drift": [0.0]})    # a pause's drift is not the link's
    channel = f"labrig-op-{uuid.uuid4().hex}"
    sim = RigSim(cfg, seed=5)
    sim.fixture.warm()     # as the emulator's process does: the clamp's pieces before serving
    node = CanOpenNode(sim, can.Bus(interface="virtual", channel=channel,
                                                     ignore_config=True),
                       node_id=1, emulated=True).start()
    rig = build_rig(cfg, "can", realtime=True,
                    options={"can_interface": "virtual", "can_channel": channel})
    yield cfg, node, rig
    node.stop()
    assert node.error is None


def test_a_person_pausing_at_every_prompt_calibrates_a_can_node_held_safe(node_and_rig):
    cfg, node, rig = node_and_rig
    person = Person(rig)
    hands = Hands(ask=person, hold=lambda: calibrate_cmd.keep_safe(rig))
    person.hands = hands
    with rig:
        doc = cc.calibrate(rig, hands, cc.CalOptions(sensors="all", points=5, samples=100),
                           backend="can", device=cc.device_record(rig.daq.info))
        rig.daq.fixture("release")
    # set + review of the rest, 10 angles, 5 strain points
    assert person.prompts == 2 * (1 + 2 * 5 + 5)
    r = doc["result"]
    assert abs(r["c_p"] / cfg.sim["true_c_p"] - 1) < 0.005
    assert all(abs(c / t - 1) < 0.01 for c, t in zip(r["c_s"], cfg.sim["true_c_s"], strict=True))
    assert doc["backend"] == "can" and doc["device"]["emulated"] is True
    # Held: the node never went fail-safe in ~12 s of pauses 1.2-8 × its consumer time.
    assert node.heartbeat_events == 0
    assert node.outputs == (0.0, 0)
