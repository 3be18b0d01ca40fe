"""A bus of emulated Dynamixel X-series servos on a pseudo-terminal, for testing the LEAP
hand adapter (and anything else that speaks Protocol 2.0) without a hand.

The adapter opens `bus.path` (a /dev/pts/N) with dynamixel-sdk like a U2D2. A thread reads
instruction packets from the pty's master side and answers as servos would: PING, READ,
WRITE, SYNC_READ and SYNC_WRITE, on a 256-byte control table per servo, with the X-series
rules that matter to a driver:

- EEPROM (addresses < 64: operating mode, baud rate, ...) is writable only with torque off
  (a WRITE then answers with the access error; a SYNC_WRITE is ignored, as it has no reply);
- with torque on in current-based position mode the servo reaches its goal position at once
  (the emulator has no dynamics) and its present current is its external `load_ma`, clipped
  to the goal current: the current limit is visible from outside;
- the line's speed must be the servos' baud rate (4 Mbaud for the LEAP hand); packets sent
  at another speed are garbage to a real servo, so they go unanswered (and counted);
- PING answers model number and firmware (to the broadcast id, every servo in id order);
  REBOOT clears a hardware error; a packet whose CRC fails is answered with the CRC error
  by the servo it names.

Faults: `silence(id)` makes a servo stop answering (unplugged or browned out);
`corrupt_next_status(id)` damages the CRC of its next status packet; `fault(id, bits)` sets
its Hardware Error Status: every status packet then carries the alert bit, and an error
its Shutdown register names (overload, overheating, electrical shock) turns the torque off
and keeps it off until a REBOOT. `stats` counts every
instruction, status packet and damaged or wrong-speed packet, so tests can demand exact
numbers."""
from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

from . import protocol as p
from .protocol import XSeries as X

_SPEED_OF_TERMIOS = {getattr(termios, f"B{b}"): b for b in
                     (9600, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 2000000, 3000000, 4000000)
                     if hasattr(termios, f"B{b}")}
_BAUD_REGISTER = {bps: v for v, bps in p.BAUD_RATE_VALUES.items()}


@dataclass
class EmulatedServo:
    servo_id: int
    table: bytearray = field(default_factory=lambda: bytearray(X.TABLE_SIZE))
    load_ma: float = 0.0  # external load as motor current, mA (signed)
    answering: bool = True
    corrupt_next: bool = False

    def get(self, f: p.Field, signed: bool = False) -> int:
        return int.from_bytes(self.table[f.address:f.address + f.size], "little", signed=signed)

    def set(self, f: p.Field, value: int) -> None:
        self.table[f.address:f.address + f.size] = int(value).to_bytes(f.size, "little", signed=value < 0)

    @property
    def torque_enabled(self) -> bool:
        return bool(self.get(X.TORQUE_ENABLE))

    @property
    def hardware_error(self) -> int:
        return self.get(X.HARDWARE_ERROR_STATUS)

    def update(self) -> None:
        """The servo's response to its registers (instantaneous)."""
        if self.torque_enabled and self.get(X.OPERATING_MODE) == p.OPERATING_MODE_CURRENT_BASED_POSITION:
            self.set(X.PRESENT_POSITION, self.get(X.GOAL_POSITION, signed=True))
            limit = self.get(X.GOAL_CURRENT)
            self.set(X.PRESENT_CURRENT, int(round(max(-limit, min(limit, self.load_ma)))))
        else:
            self.set(X.PRESENT_CURRENT, 0)

    def write(self, address: int, data: bytes) -> int:
        """Apply a write; the status error (0 on success)."""
        if address + len(data) > X.TABLE_SIZE or not data:
            return p.ERR_DATA_LENGTH
        if address < X.EEPROM_END and self.torque_enabled:
            return p.ERR_ACCESS
        if address == X.TORQUE_ENABLE.address and data[0] and self.hardware_error & self.get(X.SHUTDOWN):
            return p.ERR_RESULT_FAIL  # in shutdown: torque stays off until a reboot
        self.table[address:address + len(data)] = data
        self.update()
        return 0

    def read(self, address: int, length: int) -> bytes | None:
        if address + length > X.TABLE_SIZE or length == 0:
            return None
        self.update()
        return bytes(self.table[address:address + length])


class DynamixelBusEmulator:
    """Servos `ids` on one pty; use as a context manager (or `start()` / `close()`)."""

    def __init__(self, ids: Iterable[int] = range(16), baud: int = 4_000_000,
                 model_number: int = p.XC330_M288_MODEL_NUMBER, firmware: int = 52):
        if baud not in _BAUD_REGISTER:
            raise ValueError(f"baud {baud} is not an X-series rate: {sorted(_BAUD_REGISTER)}")
        self.servos: dict[int, EmulatedServo] = {}
        for i in ids:
            s = EmulatedServo(i)
            s.set(X.MODEL_NUMBER, model_number)
            s.set(X.FIRMWARE_VERSION, firmware)
            s.set(X.ID, i)
            s.set(X.BAUD_RATE, _BAUD_REGISTER[baud])
            s.set(X.SHUTDOWN, p.SHUTDOWN_DEFAULT)
            s.set(X.OPERATING_MODE, 3)  # factory default: position control
            s.set(X.GOAL_POSITION, 2048)  # 3.14 rad: the LEAP hand flat
            s.set(X.PRESENT_POSITION, 2048)
            s.set(X.POSITION_P_GAIN, 800)
            limit = p.FACTORY_CURRENT_LIMIT.get(model_number, 1750)
            s.set(X.CURRENT_LIMIT, limit)
            s.set(X.GOAL_CURRENT, limit)
            self.servos[i] = s
        self.baud = baud
        self.stats: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._parser = p.PacketParser()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # until the adapter configures the line itself
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._busy = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="dynamixel-emulator", daemon=True)

    # ---- control from the test ----------------------------------------------------------
    def servo(self, servo_id: int) -> EmulatedServo:
        return self.servos[servo_id]

    def silence(self, servo_id: int) -> None:
        with self._lock:
            self.servos[servo_id].answering = False

    def corrupt_next_status(self, servo_id: int) -> None:
        with self._lock:
            self.servos[servo_id].corrupt_next = True

    def fault(self, servo_id: int, bits: int) -> None:
        """A hardware error (`p.HW_ERROR_*` bits) on one servo, as its firmware raises one."""
        with self._lock:
            s = self.servos[servo_id]
            s.set(X.HARDWARE_ERROR_STATUS, bits)
            if bits & s.get(X.SHUTDOWN):
                s.set(X.TORQUE_ENABLE, 0)

    def settle(self, timeout: float = 2.0, quiet_s: float = 0.02) -> None:
        """Wait until every byte sent so far has been handled. Sync writes get no reply, so a
        test that checks their effect waits here first. The line must stay quiet for `quiet_s`:
        the kernel hands bytes written on the pty's far end over to this end later, on a loaded
        machine after this end already looked empty once."""
        deadline = time.monotonic() + timeout
        quiet_since = None
        while time.monotonic() < deadline:
            pending, _, _ = select.select([self._master], [], [], 0)
            now = time.monotonic()
            if pending or self._busy.is_set():
                quiet_since = None
            elif quiet_since is None:
                quiet_since = now
            elif now - quiet_since >= quiet_s:
                return
            time.sleep(0.001)
        raise TimeoutError("the Dynamixel emulator is still busy")

    def wait_for(self, stat: str, value: int, timeout: float = 2.0) -> None:
        """Wait until the counter `stat` reaches `value` (a test's check of an effect that
        comes back with no reply to wait on)."""
        deadline = time.monotonic() + timeout
        while self.snapshot().get(stat, 0) < value:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the Dynamixel emulator's {stat} is {self.snapshot().get(stat, 0)}, not {value}, "
                                   f"after {timeout:g} s")
            time.sleep(0.001)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.stats)

    # ---- lifecycle ----------------------------------------------------------------------
    def start(self) -> "DynamixelBusEmulator":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ---- the bus ------------------------------------------------------------------------
    def line_speed(self) -> int | None:
        """The speed the other end set on the line (None if not a known rate)."""
        return _SPEED_OF_TERMIOS.get(termios.tcgetattr(self._master)[5])

    def _serve(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.05)
            if not ready:
                continue
            self._busy.set()
            try:
                self._answer()
            finally:
                self._busy.clear()

    def _answer(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except OSError:  # the other end is between close and reopen
            time.sleep(0.005)
            return
        with self._lock:
            self.stats["bytes_in"] += len(data)
            before = self._parser.crc_errors
            packets = self._parser.push(data)
            self.stats["crc_errors"] += self._parser.crc_errors - before
            reply = b"".join(self._crc_error_reply(i) for i in self._parser.bad_packet_ids[before:])
            reply += b"".join(self._handle(pk) for pk in packets)
            if reply:
                self.stats["bytes_out"] += len(reply)
        if reply:
            os.write(self._master, reply)

    def _crc_error_reply(self, servo_id: int) -> bytes:
        s = self.servos.get(servo_id)
        if s is None or not s.answering or self.line_speed() != self.baud:
            return b""
        self.stats["crc_error_replies"] += 1
        return self._status(s, p.ERR_CRC)

    def _handle(self, pk: p.Packet) -> bytes:
        if self.line_speed() != self.baud:
            self.stats["wrong_speed_packets"] += 1  # a real servo would see noise
            return b""
        name = {p.PING: "ping", p.READ: "read", p.WRITE: "write", p.SYNC_READ: "sync_read",
                p.SYNC_WRITE: "sync_write", p.REBOOT: "reboot"}.get(pk.instruction)
        if name is None:
            self.stats["unknown_instructions"] += 1
            return b""
        self.stats[name] += 1
        if pk.instruction in (p.SYNC_READ, p.SYNC_WRITE):
            return self._sync(pk)
        if pk.instruction == p.PING and pk.servo_id == p.BROADCAST_ID:
            return b"".join(self._ping(s) for _, s in sorted(self.servos.items()) if s.answering)
        s = self.servos.get(pk.servo_id)
        if s is None or not s.answering:
            return b""
        if pk.instruction == p.PING:
            return self._ping(s)
        if pk.instruction == p.REBOOT:  # the firmware restarts: no error, torque off, holding where it is
            s.set(X.HARDWARE_ERROR_STATUS, 0)
            s.set(X.TORQUE_ENABLE, 0)
            s.set(X.GOAL_POSITION, s.get(X.PRESENT_POSITION, signed=True))
            return self._status(s, 0)
        if len(pk.params) < 2:
            return self._status(s, p.ERR_DATA_LENGTH)
        address = pk.params[0] | (pk.params[1] << 8)
        if pk.instruction == p.READ:
            length = pk.params[2] | (pk.params[3] << 8) if len(pk.params) >= 4 else 0
            data = s.read(address, length)
            return self._status(s, p.ERR_DATA_LENGTH) if data is None else self._status(s, 0, data)
        return self._status(s, s.write(address, pk.params[2:]))

    def _sync(self, pk: p.Packet) -> bytes:
        address = pk.params[0] | (pk.params[1] << 8)
        length = pk.params[2] | (pk.params[3] << 8)
        rest = pk.params[4:]
        out = b""
        if pk.instruction == p.SYNC_READ:
            for i in rest:  # servos answer in the order the instruction lists them
                s = self.servos.get(i)
                if s is not None and s.answering:
                    data = s.read(address, length)
                    out += self._status(s, 0, data) if data is not None else self._status(s, p.ERR_DATA_LENGTH)
            return out
        for k in range(0, len(rest) - length + 1, length + 1):
            s = self.servos.get(rest[k])
            if s is not None and s.answering:
                if s.write(address, rest[k + 1:k + 1 + length]):
                    self.stats["sync_write_rejected"] += 1
        return out

    def _ping(self, s: EmulatedServo) -> bytes:
        return self._status(s, 0, s.read(X.MODEL_NUMBER.address, 2) + s.read(X.FIRMWARE_VERSION.address, 1))

    def _status(self, s: EmulatedServo, error: int, params: bytes = b"") -> bytes:
        self.stats["status_sent"] += 1
        if s.hardware_error:
            error |= p.ERR_ALERT
        pkt = p.status_packet(s.servo_id, error, params)
        if s.corrupt_next:
            s.corrupt_next = False
            self.stats["status_corrupted"] += 1
            pkt = pkt[:-1] + bytes([pkt[-1] ^ 0xFF])
        return pkt
