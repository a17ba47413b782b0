"""The CAN backend's object map (drivers/can/objects.py) against its EDS and the CiA 301/401 specs.

Independent truth: the EDS as canopen's importer reads it (what both sides load), and the byte
layouts and values the CiA 301/401 specs give (heartbeat and mapping encodings, the predefined
connection set's COB-IDs, device type 401 with DI, DO, AI and AO).
"""

from __future__ import annotations

import struct

import canopen
import pytest
from canopen.objectdictionary import datatypes as dt

import drivers.can.objects as obj
from drivers.can import CanSettings

NODE = 5


@pytest.fixture(scope="module")
def od():
    return canopen.import_od(str(obj.EDS_PATH), NODE)


def test_the_eds_ships_beside_the_module_and_loads_in_canopen(od):
    assert obj.EDS_PATH.is_file()
    assert od[obj.DEVICE_TYPE].default == obj.DEVICE_TYPE_401


def test_device_type_is_profile_401_with_di_do_ai_ao():
    # CiA 401: low word the profile number, bits 16-19 DI, DO, AI, AO
    assert obj.DEVICE_TYPE_401 & 0xFFFF == 401
    assert (obj.DEVICE_TYPE_401 >> 16) & 0xF == 0b1111


@pytest.mark.parametrize("index, sub, data_type, access", [
    (obj.DEVICE_TYPE, None, dt.UNSIGNED32, "ro"),
    (obj.ERROR_REGISTER, None, dt.UNSIGNED8, "ro"),
    (obj.PRODUCER_HEARTBEAT, None, dt.UNSIGNED16, "rw"),
    (obj.CONSUMER_HEARTBEAT, 1, dt.UNSIGNED32, "rw"),
    (obj.IDENTITY, 1, dt.UNSIGNED32, "ro"),
    (obj.IDENTITY, 4, dt.UNSIGNED32, "ro"),
    (obj.ERROR_BEHAVIOUR, 1, dt.UNSIGNED8, "rw"),
    (obj.DI_8, 1, dt.UNSIGNED8, "ro"),
    (obj.DO_8, 1, dt.UNSIGNED8, "rw"),
    (obj.DO_ERROR_MODE, 1, dt.UNSIGNED8, "rw"),
    (obj.DO_ERROR_VALUE, 1, dt.UNSIGNED8, "rw"),
    (obj.AI_16, 1, dt.INTEGER16, "ro"),
    (obj.AI_16, 4, dt.INTEGER16, "ro"),
    (obj.AO_16, 1, dt.INTEGER16, "rw"),
    (obj.AI_INTERRUPT_ENABLE, None, dt.BOOLEAN, "rw"),
    (obj.AO_ERROR_MODE, 1, dt.UNSIGNED8, "rw"),
    (obj.AO_ERROR_VALUE, 1, dt.INTEGER32, "rw"),
])
def test_each_object_the_host_uses_is_in_the_eds_with_its_type(od, index, sub, data_type, access):
    var = od[index] if sub is None else od[index][sub]
    assert var.data_type == data_type
    assert var.access_type == access


def test_the_analog_inputs_are_integer16_as_cia_401_says_not_unsigned(od):
    assert [od[obj.AI_16][k].data_type for k in range(1, obj.N_AI + 1)] == [dt.INTEGER16] * 4
    assert od[obj.AI_16][0].default == obj.N_AI


def test_the_pdo_set_matches_the_eds_defaults(od):
    for label, comm, mapping, base, trans, entries in obj.PDO_SET:
        assert od[comm][1].default == base + NODE, label      # $NODEID+base resolved
        assert od[comm][2].default == trans, label
        assert od[mapping][0].default == len(entries), label
        assert [od[mapping][k].default for k in range(1, len(entries) + 1)] == list(entries)


def test_mapping_entries_are_coded_as_cia_301_has_them():
    assert obj.map_entry(0x6401, 2, 16) == 0x64010210
    assert obj.TPDO2_MAP == (0x64010110, 0x64010210, 0x64010310, 0x64010410)
    assert obj.RPDO2_MAP == (0x64110110,)
    assert obj.TPDO1_MAP == (0x60000108,)


def test_the_pdo_layouts_fit_their_mappings_and_are_little_endian(od):
    for layout, entries in ((obj.TPDO1_LAYOUT, obj.TPDO1_MAP), (obj.TPDO2_LAYOUT, obj.TPDO2_MAP),
                            (obj.RPDO1_LAYOUT, obj.RPDO1_MAP), (obj.RPDO2_LAYOUT, obj.RPDO2_MAP)):
        assert layout.size * 8 == sum(e & 0xFF for e in entries)
        for e in entries:           # each mapped object is mappable
            assert od[e >> 16][(e >> 8) & 0xFF].pdo_mappable
    assert obj.TPDO2_LAYOUT.pack(1, -1, 0x1234, -32768) == bytes.fromhex("0100ffff34120080")
    assert obj.EMCY_LAYOUT.size == 8


def test_cob_ids_are_the_predefined_connection_set():
    assert (obj.tpdo1(NODE), obj.tpdo2(NODE), obj.rpdo1(NODE), obj.rpdo2(NODE)) == \
        (0x185, 0x285, 0x205, 0x305)
    assert (obj.emcy(NODE), obj.heartbeat(NODE), obj.SYNC) == (0x85, 0x705, 0x080)
    with pytest.raises(ValueError, match="1..127"):
        obj.tpdo1(128)
    with pytest.raises(ValueError, match="1..127"):
        obj.heartbeat(0)


def test_consumer_heartbeat_entry_is_producer_id_and_ms():
    # CiA 301 0x1016: bits 16-23 node id, 0-15 the time in ms; little-endian on the wire
    assert obj.consumer_heartbeat(0x7F, 50) == 0x007F0032
    assert struct.pack("<I", obj.consumer_heartbeat(0x7F, 50)) == bytes.fromhex("32007f00")
    with pytest.raises(ValueError, match="ms"):
        obj.consumer_heartbeat(1, 0)


def test_clamp16_holds_full_scale():
    assert (obj.clamp16(40000), obj.clamp16(-40000), obj.clamp16(7)) == (32767, -32768, 7)


def test_settings_derive_the_values_written_at_open():
    s = CanSettings(node_id=NODE, host_id=100, node_heartbeat_s=0.05, consumer_timeout_s=0.08,
                    host_heartbeat_s=0.02)
    assert s.producer_heartbeat_ms == 50
    assert s.consumer_heartbeat == (100 << 16) | 80
    assert s.watchdog_s == 0.08
    assert s.node_lost_s == pytest.approx(0.15)


@pytest.mark.parametrize("kw, match", [
    ({"node_id": 0}, "node_id must be a CANopen node id"),
    ({"node_id": 5, "host_id": 5}, "host_id must differ"),
    ({"host_heartbeat_s": 0.06}, "host_heartbeat_s must be shorter"),
    ({"consumer_timeout_s": 0.0004, "host_heartbeat_s": 0.0001}, "at least 1 ms"),
    ({"ai_scale": (1.0,)}, "ai_scale must have 4 entries"),
    ({"ai_scale": (1.0, 0.0, 1.0, 1.0)}, r"ai_scale\[1\] must not be 0"),
    ({"ao_offset": float("nan")}, "ao_offset must be a finite number"),
    ({"enable_bit": 8}, "enable_bit must be a bit"),
    ({"product_code": -1}, "product_code must be an unsigned 32-bit"),
    ({"interface": ""}, "interface must be"),
])
def test_bad_settings_are_one_line_naming_the_field(kw, match):
    with pytest.raises(ValueError, match=match) as ei:
        CanSettings(**kw)
    assert "\n" not in str(ei.value)
