"""Dynamixel Protocol 2.0 as the e-Manual describes it, for the emulator (the adapter speaks
it through dynamixel-sdk), and the X-series control table the LEAP hand's XC330 servos use.

Packet: FF FF FD 00 | id | length (2, LE: instruction + parameters + CRC) | instruction |
parameters | CRC-16 (2, LE). The CRC (polynomial 0x8005, no reflection, initial 0) covers
everything before it, after byte stuffing: inside the instruction and parameters, every
FF FF FD is followed by an extra FD so that no header appears in a packet's body."""
from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

# Instructions
PING = 0x01
READ = 0x02
WRITE = 0x03
REBOOT = 0x08
SYNC_READ = 0x82
SYNC_WRITE = 0x83
STATUS = 0x55

# Status error field (the low 7 bits; 0x80 is the hardware-error alert)
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80  # set in every status packet while the servo's Hardware Error Status is not 0

# Hardware Error Status (address 70) bits, as the X-series e-Manual lists them
HW_ERROR_INPUT_VOLTAGE = 0x01
HW_ERROR_OVERHEATING = 0x04
HW_ERROR_MOTOR_ENCODER = 0x08
HW_ERROR_ELECTRICAL_SHOCK = 0x10
HW_ERROR_OVERLOAD = 0x20
HW_ERROR_NAMES = {HW_ERROR_INPUT_VOLTAGE: "input voltage", HW_ERROR_OVERHEATING: "overheating",
                  HW_ERROR_MOTOR_ENCODER: "motor encoder", HW_ERROR_ELECTRICAL_SHOCK: "electrical shock",
                  HW_ERROR_OVERLOAD: "overload"}
#: the Shutdown register's (63) factory value: these errors turn the torque off
SHUTDOWN_DEFAULT = HW_ERROR_OVERHEATING | HW_ERROR_ELECTRICAL_SHOCK | HW_ERROR_OVERLOAD


def hardware_error_names(bits: int) -> list[str]:
    """The causes in a Hardware Error Status value, in bit order."""
    return [name for bit, name in HW_ERROR_NAMES.items() if bits & bit] or [f"unknown bits {bits:#04x}"]


@dataclass(frozen=True)
class Field:
    address: int
    size: int


class XSeries:
    """Control-table addresses (X-series, e.g. XC330-M288-T) that the adapter and the emulator use."""

    MODEL_NUMBER = Field(0, 2)
    FIRMWARE_VERSION = Field(6, 1)
    ID = Field(7, 1)
    BAUD_RATE = Field(8, 1)
    RETURN_DELAY_TIME = Field(9, 1)
    OPERATING_MODE = Field(11, 1)
    CURRENT_LIMIT = Field(38, 2)
    SHUTDOWN = Field(63, 1)
    TORQUE_ENABLE = Field(64, 1)  # EEPROM (addresses below) is writable only while this is 0
    HARDWARE_ERROR_STATUS = Field(70, 1)
    POSITION_D_GAIN = Field(80, 2)
    POSITION_I_GAIN = Field(82, 2)
    POSITION_P_GAIN = Field(84, 2)
    GOAL_CURRENT = Field(102, 2)
    GOAL_POSITION = Field(116, 4)
    PRESENT_CURRENT = Field(126, 2)
    PRESENT_VELOCITY = Field(128, 4)
    PRESENT_POSITION = Field(132, 4)
    #: present current, velocity and position are adjacent: one sync read of 10 bytes from 126
    PRESENT_CURRENT_VELOCITY_POSITION = Field(126, 10)
    TABLE_SIZE = 256
    EEPROM_END = 64


OPERATING_MODE_CURRENT_BASED_POSITION = 5
#: Baud Rate register value -> bits per second (X-series)
BAUD_RATE_VALUES = {0: 9600, 1: 57_600, 2: 115_200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
#: Model Number (address 0) of the X330 servos, from their e-Manual control tables
XL330_M288_MODEL_NUMBER = 1200
XC330_T288_MODEL_NUMBER = 1220
XC330_M288_MODEL_NUMBER = 1240  # the LEAP hand's servo (XC330-M288-T)
#: Present Current (126) and Goal Current (102) units, mA a unit, by model number: the
#: e-Manual gives 1.0 [mA] for each of these (LEAP_Hand_API's 1.34 is the XH series' figure)
CURRENT_MA_PER_UNIT = {XL330_M288_MODEL_NUMBER: 1.0, XC330_T288_MODEL_NUMBER: 1.0, XC330_M288_MODEL_NUMBER: 1.0}
#: Current Limit (38) at the factory, by model number (the Goal Current may not exceed it)
FACTORY_CURRENT_LIMIT = {XL330_M288_MODEL_NUMBER: 1750, XC330_T288_MODEL_NUMBER: 910, XC330_M288_MODEL_NUMBER: 2352}

#: Units of the X-series registers
POSITION_RAD_PER_TICK = 2 * 3.141592653589793 / 4096
VELOCITY_RAD_S_PER_UNIT = 0.229 * 2 * 3.141592653589793 / 60  # 0.229 rpm


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    for b in data:
        crc = ((crc << 8) ^ CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert FD after every FF FF FD in the instruction + parameters.

    The first two bytes of the header context precede the body, but they are the id and
    length, which cannot be FF FF together with a following FD of the body except through
    the body itself, so only the body is scanned (as the e-Manual specifies)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # drop the stuffing byte
        i += 1
    return bytes(out)


def build_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([servo_id, length & 0xFF, length >> 8]) + body
    crc = crc16(head)
    return head + bytes([crc & 0xFF, crc >> 8])


def status_packet(servo_id: int, error: int = 0, params: bytes = b"") -> bytes:
    return build_packet(servo_id, STATUS, bytes([error]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    servo_id: int
    instruction: int
    params: bytes  # unstuffed


class PacketParser:
    """Incremental parser: `push(bytes)` returns the complete packets; bytes before a header
    and packets whose CRC fails are dropped and counted."""

    def __init__(self):
        self.buffer = bytearray()
        self.crc_errors = 0
        self.bytes_skipped = 0
        self.bad_packet_ids: list[int] = []  # the id of each packet whose CRC failed, in order

    def push(self, data: bytes) -> list[Packet]:
        self.buffer += data
        out = []
        while True:
            start = self.buffer.find(HEADER)
            if start < 0:
                keep = 3  # a header may be split across reads
                self.bytes_skipped += max(0, len(self.buffer) - keep)
                del self.buffer[: max(0, len(self.buffer) - keep)]
                return out
            if start:
                self.bytes_skipped += start
                del self.buffer[:start]
            if len(self.buffer) < 7:
                return out
            length = self.buffer[5] | (self.buffer[6] << 8)
            total = 7 + length
            if len(self.buffer) < total:
                return out
            raw = bytes(self.buffer[:total])
            if length < 3 or crc16(raw[:-2]) != (raw[-2] | (raw[-1] << 8)):
                self.crc_errors += 1
                self.bad_packet_ids.append(raw[4])
                del self.buffer[:4]  # resync past this header
                continue
            del self.buffer[:total]
            body = unstuff(raw[7:-2])
            out.append(Packet(raw[4], body[0], body[1:]))
