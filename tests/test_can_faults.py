"""Whole slews through ``--backend can``, each ended by a fault of the node or the bus: the right
interlock, exit 3, the run recorded to its end, the last row 0 V with the amplifier disabled, and
the node's own outputs at 0 V and low afterwards (what the node applies, observed on its side).

The node is the emulated CiA 401 node (``labrig.sim.can_node``, ``emulated=True`` so that the
calibration is set by its fixture) on python-can's virtual bus in this process, in lock step with
the host's SYNCs. A calibration over CAN is made once (module fixture) and checked against the
simulated rig's true c_p and c_s, as the simulated rig's own calibration is
(tests/test_calibration.py). Faults are injected by a thread that waits until the run is armed
(the node has answered ``ARMED_AFTER`` SYNCs), as a rig's would happen mid-slew.
"""

from __future__ import annotations

import json
import math
import threading
import uuid
from pathlib import Path

import can
import pytest

import drivers.can.objects as obj
from labrig import config
from labrig.cli import main
from labrig.record import load
from labrig.safety import exit_code_for
from labrig.sim import RigSim
from labrig.sim.can_node import CanOpenNode

from can_slew_helpers import assert_recovers_true_constants
from rig_helpers import loose_rig_file

RIG = "steel-beam"      # replaced by its loosened copy (loose_rig below)
SEED = 4
ARMED_AFTER = 1500      # SYNCs: past bias removal (500) and preflight, well into the slew


@pytest.fixture(scope="module", autouse=True)
def loose_rig(tmp_path_factory):
    """The rig with its watchdogs and SYNC window loosened (tests/rig_helpers.py): a loaded test
    machine's stalls must not end the runs these tests end by the node's faults. The node's own
    heartbeats and the host's node-lost time are the shipped ones."""
    global RIG
    RIG = str(loose_rig_file(tmp_path_factory.mktemp("rig"), "steel-beam"))


pytestmark = pytest.mark.usefixtures("no_python_can_config")


class Node:
    def __init__(self, emulated: bool = True) -> None:
        self.channel = f"labrig-fault-{uuid.uuid4().hex}"
        self.sim = RigSim(config.load(RIG), seed=SEED)
        if emulated:
            # As the emulator's process does: the clamp's pieces (~1 s) built before serving,
            # or the first fixture point's SDO answer would wait for them.
            self.sim.fixture.warm()
        self.node = CanOpenNode(self.sim, can.Bus(interface="virtual", channel=self.channel,
                                                  ignore_config=True),
                                node_id=1, emulated=emulated).start()

    def argv(self) -> list[str]:
        return ["--rig", RIG, "--backend", "can", "--can-interface", "virtual", "--can-channel",
                self.channel]

    def stop(self) -> None:
        self.node.stop()
        assert self.node.error is None, self.node.error


@pytest.fixture
def node():
    n = Node()
    yield n
    n.stop()


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """A calibration of the emulated node over CAN, and its JSON summary."""
    out = tmp_path_factory.mktemp("can-cal") / "cal.yaml"
    n = Node()
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("HOME", str(out.parent))
            code = main(["calibrate", *n.argv(), "--yes", "--out", str(out), "--json"])
    finally:
        n.stop()
    assert code == 0
    return out


def test_a_calibration_over_can_recovers_the_simulated_rigs_true_constants(calibration):
    from calibration import results

    doc = results.read(calibration)
    sim = config.load(RIG).sim
    assert doc["backend"] == "can" and doc["device"]["emulated"] is True
    r = doc["result"]
    assert_recovers_true_constants(r, sim)
    for got, true in zip(r["offsets_v"], sim["offsets"], strict=True):
        assert got == pytest.approx(true, abs=5e-3)


def inject_when_armed(n: Node, fault) -> threading.Thread:
    def run() -> None:
        pause = threading.Event()
        while n.node.syncs < ARMED_AFTER and not pause.wait(0.002):
            pass
        fault(n)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def slew_with(n: Node, calibration, tmp_path, capsys, fault) -> tuple[int, dict, object]:
    t = inject_when_armed(n, fault)
    code = main(["slew", *n.argv(), "--calibration", str(calibration), "--deg", "20",
                 "--duration", "3", "--record", str(tmp_path), "--json"])
    t.join(5.0)
    out = json.loads(capsys.readouterr().out)
    return code, out, load(out["record_dir"])


def assert_stopped_safe(n: Node, code: int, out: dict, run, interlock: str) -> dict:
    # Exit 3, an interlock stop; garbage on the wire is bad input (2), as on every backend.
    assert code == exit_code_for(interlock) == (2 if interlock == "link_protocol" else 3), out
    assert out["interlocks"][0] == interlock, out["interlocks"]
    assert run.meta["exit_status"] == interlock
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
    # Stopped mid-slew, not at its end: the fault ended it.
    assert run.n_rows < 3000
    assert n.node.outputs == (0.0, 0)
    events = [e for e in run.meta["events"] if e["name"] == "interlock"]
    assert events[0]["interlock"] == interlock
    return events[0]


def _silence_heartbeat(n: Node) -> None:
    # A node whose heartbeat producer has failed while its PDOs go on (the host can tell only by
    # the heartbeat's absence).
    n.node._hb_period = 0.0
    n.node._next_hb = math.inf


def _leave_operational(n: Node) -> None:
    # Another master on the bus (a configuration tool, say) puts the node in pre-operational.
    with can.Bus(interface="virtual", channel=n.channel, ignore_config=True) as other:
        other.send(can.Message(arbitration_id=obj.NMT, is_extended_id=False,
                               data=bytes((obj.NMT_PRE_OPERATIONAL, 1))))


@pytest.mark.parametrize("fault, interlock, detail", [
    (lambda n: n.node.skip_syncs(1), "dropped_samples", "1 sample dropped"),
    (_silence_heartbeat, "device_watchdog", "heartbeat"),
    (_leave_operational, "device_fault", "left operational"),
    (lambda n: n.node.replace_tpdo2(b"\x00" * 7), "link_protocol", "7 bytes"),
], ids=["tpdo-missing", "heartbeat-lost", "left-operational", "wrong-length"])
def test_a_fault_of_the_node_stops_the_slew_at_0_v_disabled_and_recorded(
        node, calibration, tmp_path, capsys, fault, interlock, detail):
    code, out, run = slew_with(node, calibration, tmp_path, capsys, fault)
    first = assert_stopped_safe(node, code, out, run, interlock)
    assert detail in first["detail"], first


def test_an_emcy_names_its_code_and_meaning(node, calibration, tmp_path, capsys):
    code, out, run = slew_with(node, calibration, tmp_path, capsys,
                               lambda n: n.node.emcy(0x4210))
    first = assert_stopped_safe(node, code, out, run, "device_fault")
    assert "EMCY 0x4210" in first["detail"] and "temperature" in first["detail"].lower(), first


def test_a_slew_on_a_node_that_is_not_the_rig_files_is_link_protocol_never_armed(
        calibration, tmp_path, capsys):
    n = Node()                                   # labrig's own identity (objects.LABRIG_*)
    try:
        text = Path(RIG).read_text().replace("can:\n", "can:\n  product_code: 0x7777\n")
        rig = tmp_path / "steel-beam.yaml"
        rig.write_text(text)
        argv = ["slew", *n.argv(), "--calibration", str(calibration), "--record",
                str(tmp_path / "runs")]
        argv[argv.index("--rig") + 1] = str(rig)
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: link_protocol: can rig: node 1 on ") and "\n" not in err
        assert "(product code) is" in err and "the settings expect 0x00007777" in err
        assert "never armed" in err
        assert n.node.state == obj.STATE_PRE_OPERATIONAL and n.node.rpdos == 0
        assert n.node.outputs == (0.0, 0)
    finally:
        n.stop()


def test_an_emulated_nodes_calibration_never_arms_a_real_module(calibration, capsys):
    """The node is asked who it is before the slew reads its calibration (``Rig.identify``): a
    module without the emulator's 0x2F00 is hardware, and the emulator's calibration is refused."""
    hw = Node(emulated=False)
    try:
        assert main(["slew", *hw.argv(), "--calibration", str(calibration), "--no-record"]) == 2
        err = capsys.readouterr().err.strip()
        assert "was made on an emulated device, the device now attached is hardware" in err
        assert "\n" not in err and hw.node.rpdos == 0 and hw.node.outputs == (0.0, 0)
    finally:
        hw.stop()


def test_an_emulated_node_serving_another_rig_is_link_protocol(calibration, capsys):
    n = Node()                                  # serves steel-beam
    try:
        argv = n.argv()
        argv[argv.index("--rig") + 1] = "solar-panel"
        assert main(["calibrate", *argv, "--yes"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith("the emulated node 1 on virtual:" + n.channel + " serves rig "
                            "'steel-beam', the rig file is 'solar-panel'; nothing written"), err
        assert n.node.state == obj.STATE_PRE_OPERATIONAL and n.node.rpdos == 0
    finally:
        n.stop()
