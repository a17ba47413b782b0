"""The labrig I/O node's object map (CiA 401 on CiA 301), COB-IDs and the cyclic PDOs' layouts.

One place for every index both sides use: the host (:mod:`drivers.can.daq`) writes these objects
at open and decodes these PDOs each tick; the emulated node serves the same map from the same EDS
(``labrig_io401.eds``, :data:`EDS_PATH`), and ``tests/drivers/test_can_objects.py`` checks the
two agree.

Mapping entries (0x16xx/0x1Axx) are coded as CiA 301 has them:
``index << 16 | subindex << 8 | bits``.
"""

from __future__ import annotations

import struct
from functools import partial
from pathlib import Path

EDS_PATH = Path(__file__).with_name("labrig_io401.eds")

# ---- CiA 301 communication objects ------------------------------------------------------------
DEVICE_TYPE = 0x1000            # U32: profile 401 in the low word, I/O classes in bits 16-19
ERROR_REGISTER = 0x1001         # U8
COB_ID_SYNC = 0x1005            # U32: bits 0-10 the COB-ID; bit 30 set: this node produces SYNC
SYNC_GENERATE = 1 << 30         # 0x1005 bit 30 (CiA 301): the node is the SYNC producer
COMM_CYCLE_PERIOD = 0x1006      # U32: the SYNC producer's period, µs (0: none)
COB_ID_EMCY = 0x1014            # U32
CONSUMER_HEARTBEAT = 0x1016     # ARRAY of U32: (producer node id << 16) | time in ms
PRODUCER_HEARTBEAT = 0x1017     # U16: heartbeat period, ms (0 = off)
IDENTITY = 0x1018               # RECORD: :01 vendor id, :02 product code, :03 revision, :04 serial
ERROR_BEHAVIOUR = 0x1029        # ARRAY of U8: :01 communication error → 0 pre-op, 1 none, 2 stop
RPDO_COMM = 0x1400              # + k-1 for RPDO k: :01 COB-ID, :02 transmission type
RPDO_MAP = 0x1600               # + k-1: :00 count, :01.. entries
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00

# ---- CiA 401 device profile objects -------------------------------------------------------------
DI_8 = 0x6000                   # Read input 8-bit, :01 the rig's digital inputs
DO_8 = 0x6200                   # Write output 8-bit, :01 amplifier enable, brake release
DO_ERROR_MODE = 0x6206          # U8 per byte: bit set = that output takes its error value
DO_ERROR_VALUE = 0x6207         # U8 per byte: the outputs' values on a communication error
AI_16 = 0x6401                  # Read analog input 16-bit (INTEGER16, left-adjusted counts)
AO_16 = 0x6411                  # Write analog output 16-bit (INTEGER16)
AI_INTERRUPT_ENABLE = 0x6423    # BOOLEAN: gates event-driven AI TPDOs (not used with SYNC)
AO_ERROR_MODE = 0x6443          # U8 per channel: 1 = take the error value on a comm. error
AO_ERROR_VALUE = 0x6444         # I32 per channel: the command on a communication error

DEVICE_TYPE_401 = 0x000F0191    # profile 401 with DI (bit 16), DO (17), AI (18), AO (19)
IDENTITY_SUBS = {"vendor id": 1, "product code": 2, "revision": 3, "serial number": 4}
# labrig's own node (the EDS's 0x1018 defaults; labrig has no CiA-assigned vendor id): what the
# emulated node reports where the rig file's can: section names no identity.
LABRIG_VENDOR_ID = 0x00000000
LABRIG_PRODUCT_CODE = 0x00004010
LABRIG_REVISION = 0x00010000
LABRIG_SERIAL_NUMBER = 0x00000001
OBJECT_MAP_VERSION = 1          # this map's version (the EDS's FileVersion): a device's protocol

# ---- manufacturer-specific objects of the EMULATED node only (not in the EDS) -----------------
# A real module has none of these and answers an upload of EMULATOR:01 with SDO abort
# ABORT_NOT_IN_OD: that is how the host tells an emulator from hardware.
EMULATOR = 0x2F00               # RECORD: :01 the emulator's mark (U32 EMULATOR_MAGIC), :02 the rig
EMULATOR_FLAG, EMULATOR_RIG = 1, 2  # served (VISIBLE_STRING), :03 the command V and :04 the digital
EMULATOR_AO, EMULATOR_DO = 3, 4     # outputs the simulated rig is driven with now (REAL64, U8; ro)
# Not a bare 1: a real module may have a vendor object at 0x2F00 of its own, which must not pass
# for the emulator (its 0x2F01 could be anything).
EMULATOR_MAGIC = int.from_bytes(b"lrig", "little")
FIXTURE = 0x2F01                # RECORD: a calibration point set on the simulated mechanics
FIXTURE_OP = 1                  # U8: an index into FIXTURE_OPS
FIXTURE_VALUE = 2               # REAL64: rad, N or m (the point's value)
FIXTURE_DIRECTION = 3           # INTEGER8: an angle's approach, +1 from below, -1 from above, 0
FIXTURE_GO = 4                  # U8, write 1: apply op/value/direction now (confirmed once applied)
FIXTURE_WHY = 5                 # VISIBLE_STRING, ro: why the last point was refused
FIXTURE_OPS = ("release", "rest", "angle", "load", "deflection")
ABORT_NOT_IN_OD = 0x06020000    # CiA 301 SDO abort: object does not exist in the dictionary
ABORT_NO_SUBINDEX = 0x06090011  # CiA 301 SDO abort: sub-index does not exist
ABORT_VALUE_RANGE = 0x06090030  # CiA 301 SDO abort: value range of parameter exceeded
ABORT_NOT_STORED = 0x08000020   # CiA 301 SDO abort: data cannot be transferred or stored to the app

COUNT_V = 10.0 / 32768          # V per count of ±10 V over the INTEGER16 range: the default
#                                 scaling of a module whose data sheet says nothing else
N_AI = 4                        # 0x6401:01..04: pot and three strain bridges
N_AO = 1                        # 0x6411:01: the amplifier command
N_DO = 8                        # 0x6200:01: one byte of digital outputs
N_DI = 8                        # 0x6000:01: one byte of digital inputs

# ---- COB-IDs (CiA 301 predefined connection set) ------------------------------------------------
NMT = 0x000
SYNC = 0x080
EMCY_BASE = 0x080
TPDO1_BASE, RPDO1_BASE = 0x180, 0x200
TPDO2_BASE, RPDO2_BASE = 0x280, 0x300
SDO_TX_BASE, SDO_RX_BASE = 0x580, 0x600
HEARTBEAT_BASE = 0x700
COB_ID_INVALID = 0x80000000     # bit 31 of a PDO's COB-ID: the PDO does not exist (disabled)

# NMT commands (CiA 301, COB-ID 0) and the states a heartbeat reports (COB-ID 0x700 + id)
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL = 0x01, 0x02, 0x80
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82
STATE_BOOTUP, STATE_STOPPED, STATE_OPERATIONAL, STATE_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
STATE_NAMES = {STATE_BOOTUP: "boot-up", STATE_STOPPED: "stopped",
               STATE_OPERATIONAL: "operational", STATE_PRE_OPERATIONAL: "pre-operational"}

# Transmission types (CiA 301, 0x14xx/0x18xx:02): 1 = on every SYNC, 255 = on reception / event
TRANS_SYNC_EVERY = 1
TRANS_EVENT = 255
ERROR_BEHAVIOUR_PRE_OPERATIONAL = 0


def _check_node(node_id: int) -> int:
    if type(node_id) is not int or not 1 <= node_id <= 127:
        raise ValueError(f"CANopen node id must be an integer in 1..127, got {node_id!r}")
    return node_id


def cob_id(base: int, node_id: int) -> int:
    """The COB-ID of one of node ``node_id``'s objects: its function code's ``base`` + the id
    (CiA 301's pre-defined connection set)."""
    return base + _check_node(node_id)


# The node's COB-IDs by object: TPDO1 (digital inputs), TPDO2 (analog inputs), RPDO1 (digital
# outputs), RPDO2 (analog output), EMCY (0x1014's default), and a heartbeat produced by an id
# (the node's, or the host's own).
tpdo1 = partial(cob_id, TPDO1_BASE)
tpdo2 = partial(cob_id, TPDO2_BASE)
rpdo1 = partial(cob_id, RPDO1_BASE)
rpdo2 = partial(cob_id, RPDO2_BASE)
emcy = partial(cob_id, EMCY_BASE)
heartbeat = partial(cob_id, HEARTBEAT_BASE)


def consumer_heartbeat(producer_id: int, time_ms: int) -> int:
    """0x1016 entry (CiA 301 consumer heartbeat time): the producer's node id in bits 16-23,
    the time in ms in bits 0-15."""
    if type(time_ms) is not int or not 1 <= time_ms <= 0xFFFF:
        raise ValueError(f"consumer heartbeat time must be 1..65535 ms, got {time_ms!r}")
    return (_check_node(producer_id) << 16) | time_ms


def map_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (CiA 301, 0x16xx/0x1Axx): ``index << 16 | subindex << 8 | bits``."""
    return (index << 16) | (subindex << 8) | bits


# The PDO set both sides use: (communication index, mapping index, COB-ID base, transmission
# type, mapping entries). TPDOs are sent on every SYNC; RPDOs are applied on reception (RPDO2 at
# the next SYNC instead, type 1, with CanSettings.command_at_sync: see drivers.can.daq).
TPDO1_MAP = (map_entry(DI_8, 1, 8),)
TPDO2_MAP = tuple(map_entry(AI_16, k, 16) for k in range(1, N_AI + 1))
RPDO1_MAP = (map_entry(DO_8, 1, 8),)
RPDO2_MAP = (map_entry(AO_16, 1, 16),)
PDO_SET = (
    ("TPDO1", TPDO_COMM, TPDO_MAP, TPDO1_BASE, TRANS_SYNC_EVERY, TPDO1_MAP),
    ("TPDO2", TPDO_COMM + 1, TPDO_MAP + 1, TPDO2_BASE, TRANS_SYNC_EVERY, TPDO2_MAP),
    ("RPDO1", RPDO_COMM, RPDO_MAP, RPDO1_BASE, TRANS_EVENT, RPDO1_MAP),
    ("RPDO2", RPDO_COMM + 1, RPDO_MAP + 1, RPDO2_BASE, TRANS_EVENT, RPDO2_MAP),
)

# The cyclic PDOs' payloads (CiA 301: little-endian), compiled once for the tick path.
TPDO1_LAYOUT = struct.Struct("<B")          # 0x6000:01
TPDO2_LAYOUT = struct.Struct("<4h")         # 0x6401:01..04
RPDO1_LAYOUT = struct.Struct("<B")          # 0x6200:01
RPDO2_LAYOUT = struct.Struct("<h")          # 0x6411:01
EMCY_LAYOUT = struct.Struct("<HB5s")        # error code, error register (0x1001), vendor bytes
HEARTBEAT_LAYOUT = struct.Struct("<B")      # NMT state
INT16_MIN, INT16_MAX = -0x8000, 0x7FFF

# EMCY error codes the node sends (CiA 301's error code classes; canopen's EmcyError names them).
EMCY_NO_ERROR = 0x0000
EMCY_HEARTBEAT = 0x8130         # life guard / heartbeat error
EMCY_GENERIC = 0x1000
EMCY_OUTPUT_OVERLOAD = 0x2300   # current, device output side: the amplifier reports a fault
EMCY_INPUT_OVERRANGE = 0xFF01   # manufacturer specific: an analog input beyond its range


def clamp16(counts: int) -> int:
    """An integer fit for INTEGER16 (a command beyond full scale is held at full scale)."""
    return INT16_MIN if counts < INT16_MIN else (INT16_MAX if counts > INT16_MAX else counts)
