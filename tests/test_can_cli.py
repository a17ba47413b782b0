"""The CAN backend as the commands see it: the rig file's ``can:`` section, the command line over
it, python-can's own configuration under both, and every way a connection fails — one line,
exit 2, nothing armed (the node's outputs observed at 0 V and disabled).

The node is the emulated CiA 401 node (``labrig.sim.can_node``) on python-can's virtual bus in this
process; python-can's configuration is isolated (no ~/.canrc, no CAN_* variables) by the fixture.
"""

from __future__ import annotations

import uuid

import can
import pytest

import drivers.can.objects as obj
from labrig import config
from labrig.backends import can as can_backend
from labrig.cli import main
from labrig.errors import BadInput, ConfigError
from labrig.sim import RigSim
from labrig.sim.can_node import CanOpenNode

RIG = "steel-beam"


pytestmark = pytest.mark.usefixtures("no_python_can_config")


def rig_file(tmp_path, can_section: str, wiring: str = "") -> str:
    text = (config.RIGS_DIR / f"{RIG}.yaml").read_text()
    path = tmp_path / "rig.yaml"
    path.write_text(text + "\n" + can_section + "\n" + wiring + "\n")
    return str(path)


def test_settings_come_from_the_section_and_the_wiring():
    cfg = config.load(RIG)
    cfg = cfg.replace(can={"interface": "virtual", "channel": "x", "node_id": 9, "bitrate": 500_000,
                           "vendor_id": 0xABCD, "ai_scale": [1e-3, 2e-3, 3e-3, 4e-3],
                           "ai_offset": [0.1, 0.2, 0.3, 0.4], "ao_scale": 5e-4,
                           "host_heartbeat": 0.02, "sync_window": 0.004})
    s = can_backend.settings(cfg, {})
    assert (s.interface, s.channel, s.node_id, s.bitrate) == ("virtual", "x", 9, 500_000)
    assert s.vendor_id == 0xABCD and s.product_code is None
    assert s.ai_scale == (1e-3, 2e-3, 3e-3, 4e-3) and s.ai_offset == (0.1, 0.2, 0.3, 0.4)
    assert s.ao_scale == 5e-4 and s.host_heartbeat_s == 0.02 and s.sync_window_s == 0.004
    # One device watchdog per rig: the node's consumer heartbeat time is wiring.watchdog.
    assert s.consumer_timeout_s == cfg.wiring.watchdog
    assert s.consumer_heartbeat == (127 << 16) | round(cfg.wiring.watchdog * 1e3)
    w = cfg.wiring
    assert (s.enable_bit, s.brake_bit, s.limit_low_bit, s.limit_high_bit) == (
        w.enable_bit, w.brake_bit, w.limit_low_bit, w.limit_high_bit)


def test_an_slcan_adapters_serial_baud_rate_reaches_its_bus():
    cfg = config.load(RIG).replace(can={"interface": "slcan", "channel": "/dev/ttyUSB0",
                                        "tty_baudrate": 921600})
    s = can_backend.settings(cfg, {})
    assert dict(s.bus_options) == {"tty_baudrate": 921600}


def test_the_command_line_overrides_the_rig_file():
    cfg = config.load(RIG).replace(can={"interface": "socketcan", "channel": "can0"})
    s = can_backend.settings(cfg, {"can_interface": "virtual", "can_channel": "vc",
                                   "can_bitrate": "250000", "node": "0x21"})
    assert (s.interface, s.channel, s.bitrate, s.node_id) == ("virtual", "vc", 250_000, 0x21)


def test_python_cans_configuration_decides_when_neither_names_the_interface(monkeypatch,
                                                                            tmp_path):
    cfg = config.load(RIG)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "125000")
    s = can_backend.settings(cfg, {})
    assert (s.interface, s.channel, s.bitrate) == ("virtual", "from-env", 125_000)
    # The command line's channel and bit rate still win over the configuration's.
    s = can_backend.settings(cfg, {"can_channel": "cli", "can_bitrate": "500000"})
    assert (s.channel, s.bitrate) == ("cli", 500_000)
    # A config file, as python-can reads it (~/.canrc, [default] section).
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.delenv("CAN_CHANNEL")
    monkeypatch.delenv("CAN_BITRATE")
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    s = can_backend.settings(cfg, {})
    assert (s.interface, s.channel, s.bitrate) == ("virtual", "from-file", cfg.can.bitrate)


@pytest.mark.parametrize("section, needle", [
    ("can: {bitrate: 12345}", "can.bitrate must be one of CiA 301's bit rates"),
    ("can: {node_id: 128}", "can.node_id must be within [1, 127], got 128"),
    ("can: {node_id: 5, host_id: 5}", "can.host_id must differ from node_id (5)"),
    ("can: {ai_scale: [0.001, 0.001]}", "can.ai_scale must have at least 4 entries"),
    ("can: {ai_scale: [0.001, 0, 0.001, 0.001]}", "can.ai_scale[1] must not be 0"),
    ("can: {host_heartbeat: 0.5}", "can.host_heartbeat must be shorter than wiring.watchdog"),
    ("can: {vendor_id: -1}", "can.vendor_id must be >= 0, got -1"),
    ("can: {interface: 3}", "can.interface must be a string, got 3"),
    ("can: {sync_window: 0}", "can.sync_window must be > 0, got 0"),
    ("can: {nodeid: 3}", "can.nodeid is not a known key"),
])
def test_a_bad_can_section_is_one_line_at_load(tmp_path, section, needle):
    with pytest.raises(ConfigError) as ei:
        config.load(rig_file(tmp_path, section))
    assert needle in str(ei.value) and "\n" not in str(ei.value)


@pytest.mark.parametrize("wiring, needle", [
    ("  pot_channel: 4\n  strain_channels: [1, 2, 3]",
     "wiring.pot_channel must be 0..3 on a CAN node"),
    ("  strain_channels: [1, 2, 7]", "wiring.strain_channels[2] must be 0..3 on a CAN node"),
    ("  motor_channel: 1", "wiring.motor_channel must be 0 on a CAN node"),
    ("  enable_bit: 9", "wiring.enable_bit must be 0..7 on a CAN node"),
])
def test_wiring_that_does_not_fit_the_node_is_refused_when_the_can_backend_is_chosen(
        tmp_path, capsys, wiring, needle):
    path = rig_file(tmp_path, "can: {interface: virtual}", "wiring:\n" + wiring)
    config.load(path)                    # a valid rig file (for a 16-channel serial device)
    assert main(["calibrate", "--rig", path, "--backend", "can", "--yes"]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("argv, needle", [
    (["--node", "0"], "--node must be a CANopen node id 1..127, got 0"),
    (["--node", "five"], "--node must be a CANopen node id 1..127, got 'five'"),
    (["--node", "127"], "--node 127 is the host's heartbeat id"),
    (["--can-bitrate", "12"], "--can-bitrate must be one of CiA 301's bit rates"),
    (["--can-interface", "nope"], "--can-interface: unknown python-can interface 'nope' (known:"),
    (["--can-interface", "slcan", "--can-bitrate", "800000"],
     "SLCAN has no code for 800000 bit/s"),
    ([], "no CAN interface named: give --can-interface NAME, the rig file's can.interface"),
    (["--can-interface", "slcan", "--can-channel", "/nonexistent/tty"],
     "cannot open CAN interface 'slcan' channel '/nonexistent/tty'"),
    (["--can-interface", "virtual", "--can-channel", "nobody-" + uuid.uuid4().hex],
     "no CANopen node 1 answered"),
])
@pytest.mark.parametrize("command", ["calibrate", "slew"])
def test_bad_can_options_and_links_are_one_line_exit_2(capsys, tmp_path, command, argv, needle):
    # slew asks the node who it is (Rig.identify) before it reads its calibration
    extra = ["--yes"] if command == "calibrate" else ["--no-record", "--calibration",
                                                      str(tmp_path / "none.yaml")]
    code = main([command, "--rig", RIG, "--backend", "can", *argv, *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_can_options_on_another_backend_are_refused(capsys):
    assert main(["slew", "--backend", "sim", "--can-channel", "can0", "--virtual"]) == 2
    assert "--can-channel is for --backend can, not sim" in capsys.readouterr().err


class Node:
    """The emulated node on a fresh virtual channel, in this process."""

    def __init__(self, **kw) -> None:
        self.channel = f"labrig-cli-{uuid.uuid4().hex}"
        self.sim = RigSim(config.load(RIG), seed=4)
        self.node = CanOpenNode(self.sim, can.Bus(interface="virtual", channel=self.channel,
                                                  ignore_config=True), **kw).start()

    def argv(self) -> list[str]:
        return ["--backend", "can", "--can-interface", "virtual", "--can-channel", self.channel]


@pytest.fixture
def node():
    n = Node(node_id=1, identity=(0x1234, 0x401, 1, 77))
    yield n
    n.node.stop()
    assert n.node.error is None


@pytest.mark.parametrize("section, needle", [
    ("can: {vendor_id: 0x4321}",
     "labrig calibrate: link_protocol: can rig: node 1 on virtual:{ch}: identity "
     "0x1018:01 (vendor id) is 0x00001234, the settings expect 0x00004321; nothing written"),
    ("can: {device_type: 0x30191}",
     "device type 0x1000 is 0x000f0191, the settings expect 0x00030191"),
])
def test_a_node_that_is_not_the_rig_files_is_one_line_exit_2_and_never_enabled(
        node, tmp_path, capsys, section, needle):
    path = rig_file(tmp_path, section)
    assert main(["calibrate", "--rig", path, *node.argv(), "--yes"]) == 2
    err = capsys.readouterr().err
    assert needle.format(ch=node.channel) in err and err.count("\n") == 1
    assert node.node.state == obj.STATE_PRE_OPERATIONAL    # never started
    assert node.node.outputs == (0.0, 0) and node.node.rpdos == 0


def test_an_sdo_abort_while_configuring_is_one_line_exit_2(node, capsys):
    node.node.local.object_dictionary[obj.PRODUCER_HEARTBEAT].access_type = "ro"
    assert main(["calibrate", "--rig", RIG, *node.argv(), "--yes"]) == 2
    err = capsys.readouterr().err
    assert "aborted writing producer heartbeat 0x1017" in err and "0x06010002" in err
    assert err.count("\n") == 1 and node.node.outputs == (0.0, 0)


def test_no_node_at_the_configured_id_is_one_line(node, capsys):
    assert main(["calibrate", "--rig", RIG, *node.argv(), "--node", "9", "--yes"]) == 2
    err = capsys.readouterr().err
    assert f"no CANopen node 9 answered on virtual:{node.channel} within" in err
    assert err.count("\n") == 1 and node.node.state == obj.STATE_PRE_OPERATIONAL


def test_a_bad_bitrate_from_the_environment_is_bad_input(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_BITRATE", "fast")
    with pytest.raises(BadInput, match="python-can's configuration: bitrate must be a bit rate in "
                                       "bit/s, got 'fast'"):
        can_backend.settings(config.load(RIG), {})


def test_a_hardware_calibration_arms_only_the_backend_it_was_made_through():
    from labrig.calibrations import lookup

    cal = {"file": "c.yaml", "backend": "serial",
           "result": {"sources": {"c_p": "fitted", "c_s": "fitted"}}}
    assert lookup.unusable(cal, "serial") is None
    assert lookup.unusable(cal, "can") == "c.yaml was made through backend 'serial', not 'can'"
    assert "made on hardware" in lookup.unusable(cal, "can-emulator")
