"""The LEAP hand on dynamixel-sdk: Protocol 2.0 at 4 Mbaud, current-based position mode,
one GroupSyncRead of present current + velocity + position (10 bytes from address 126) and
one GroupSyncWrite of goal positions per control step, with LEAP_Hand_API's gains and
current limit (`DynamixelHandConfig`).

Joints are the hand description's driver order; servo `ids[i]` drives joint i (the LEAP
hand: id i). Angles are converted at this boundary only: the servos count 4096 ticks a
turn and read 3.14 rad with the hand flat, where the description (the URDF) reads 0.

A servo that stops answering makes `read()` raise `ServoNotResponding` naming it (each
servo is probed with a read of its model number), within a few packet timeouts (the SDK's
estimate, about 35 ms at 4 Mbaud, or `timeout_ms`), never a hang. A sync write has no
reply, so a dead servo is found by the next read. A servo in a hardware error (overload,
overheating, ...: the alert bit of its status packets, which the SDK's GroupSyncRead drops,
so the sync read's replies are taken here) makes `read()`, or the open, raise
`ServoHardwareError` naming it and the causes its Hardware Error Status register gives;
`reboot(ids)` restarts those servos and sets the hand up again."""
from __future__ import annotations

import time
import warnings

import numpy as np
import tacdex_core
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from ..clock import MONOTONIC, Clock
from ..configs import DynamixelHandConfig
from ..devices import HandDevice
from ..errors import CommunicationError, DeviceUnavailable, ServoHardwareError, ServoNotResponding
from ..leap_joints import check_leap_joint_order
from ..states import HandState
from . import protocol as p
from .protocol import XSeries as X

PROTOCOL_VERSION = 2.0
PROBE_TRIES = 2
REBOOT_WAIT_S = 2.0  # a rebooted servo answers again within this


class DynamixelHand(HandDevice):
    def __init__(self, config: DynamixelHandConfig, hand: tacdex_core.Hand, clock: Clock = MONOTONIC, *,
                 read_only: bool = False):
        """`read_only` (a dry run): the servos are probed and read, never written (no torque,
        mode, gains or goal), and `command()` is refused."""
        super().__init__(hand, clock)
        check_leap_joint_order(hand)  # servo i must be the URDF joint the description maps to i
        self.config = config
        self.read_only = read_only
        n = len(self.joint_names)
        self.ids = list(config.ids) if config.ids else list(range(n))
        if len(self.ids) != n or len(set(self.ids)) != n or not all(0 <= i <= p.MAX_ID for i in self.ids):
            raise ValueError(f"hand ids {self.ids} must be {n} distinct servo ids (0..{p.MAX_ID}), one per joint {self.joint_names}")
        self.port = PortHandler(config.port)
        try:
            opened = self.port.openPort() and self.port.setBaudRate(config.baud)
        except Exception as e:  # pyserial's SerialException: no such device, permission denied
            raise DeviceUnavailable("hand", f"cannot open {config.port} ({e}): is the U2D2 plugged in and the port readable?") from e
        if not opened:
            raise DeviceUnavailable("hand", f"cannot set {config.port} to {config.baud} baud (dynamixel-sdk supports "
                                            "9600..4000000 in its fixed steps)")
        self.packets = PacketHandler(PROTOCOL_VERSION)
        self._reader = GroupSyncRead(self.port, self.packets, X.PRESENT_CURRENT_VELOCITY_POSITION.address,
                                     X.PRESENT_CURRENT_VELOCITY_POSITION.size)
        self._writer = GroupSyncWrite(self.port, self.packets, X.GOAL_POSITION.address, X.GOAL_POSITION.size)
        for i in self.ids:
            self._reader.addParam(i)
        self.models: dict[int, int] = {}  # servo id -> Model Number, as each last answered a probe
        self._alerts: set[int] = set()  # servos whose last probe answer carried the alert bit
        self._data: dict[int, bytes] = {}  # the last sync read's bytes per servo
        try:
            self._configure()
        except BaseException:
            self.port.closePort()
            raise

    # ---- setup --------------------------------------------------------------------------
    def _configure(self) -> None:
        c = self.config
        self._require_answers(self.ids, "the first contact")
        self._raise_hardware_errors(sorted(self._alerts), "the first contact")
        self.current_ma_per_unit = c.current_ma_per_unit or self._current_unit(self.models)
        self.current_limit_ma = c.current_limit * self.current_ma_per_unit
        if self.read_only:
            self._widen_limits_to(self.read().position)
            return
        # A hand left holding by the last run (torque on, current-based position: the safe
        # stop's grip, `torque_off_on_close = false`) keeps its goals: a torque-off to rewrite
        # the mode would drop what it holds.
        holding = self._holding()
        if not holding:
            # Operating mode is EEPROM: writable only with torque off (X-series rule).
            self._sync_write_all(X.TORQUE_ENABLE, 0)
            self._sync_write_all(X.OPERATING_MODE, p.OPERATING_MODE_CURRENT_BASED_POSITION)
        modes = {i: self._read_register(i, X.OPERATING_MODE) for i in self.ids}
        wrong = {i: m for i, m in modes.items() if m != p.OPERATING_MODE_CURRENT_BASED_POSITION}
        if wrong:
            raise CommunicationError("hand", f"servos kept operating modes {wrong} after the write of "
                                             f"{p.OPERATING_MODE_CURRENT_BASED_POSITION} (current-based position)")
        # Hold where the hand is, so enabling torque does not jump, even for a joint found past
        # the description's limits (its range then reaches to where it was found)
        state = self.read()
        self._widen_limits_to(state.position)
        if not holding:
            self._write_goal_ticks(self._ticks(state.position))
            self._sync_write_all(X.TORQUE_ENABLE, 1)
        side = set(c.side_joint_ids)

        def scaled(gain: int, servo_id: int) -> int:  # the side-to-side joints want softer gains
            return int(round(gain * c.side_gain_scale)) if servo_id in side else gain

        self._sync_write({i: scaled(c.kp, i) for i in self.ids}, X.POSITION_P_GAIN)
        self._sync_write({i: c.ki for i in self.ids}, X.POSITION_I_GAIN)
        self._sync_write({i: scaled(c.kd, i) for i in self.ids}, X.POSITION_D_GAIN)
        self._sync_write_all(X.GOAL_CURRENT, c.current_limit)

    def _holding(self) -> bool:
        """Whether every servo is torqued in current-based position mode already."""
        return all(self._read_register(i, X.TORQUE_ENABLE) == 1
                   and self._read_register(i, X.OPERATING_MODE) == p.OPERATING_MODE_CURRENT_BASED_POSITION
                   for i in self.ids)

    def release(self) -> None:
        """Torque off: the hand goes limp (what it holds falls). Only when asked: a stop and
        a close keep the grip unless `torque_off_on_close` is set."""
        self._sync_write_all(X.TORQUE_ENABLE, 0)

    def _widen_limits_to(self, position: np.ndarray) -> None:
        """A joint measured outside its description's limits keeps its place: the limit moves
        to it (with a warning), so that torque-on and the next targets never snap it back."""
        for side, limit, outside in (("lower", self.lower, position < self.lower),
                                     ("upper", self.upper, position > self.upper)):
            for j in np.flatnonzero(outside):
                warnings.warn(f"hand: joint {self.joint_names[j]!r} is at {position[j]:.2f} rad, past its {side} limit "
                              f"{limit[j]:.2f} in the hand description: held there, its range reaching to it (check the "
                              "description's limits against the hand's URDF)", UserWarning, stacklevel=3)
                limit[j] = position[j]

    def _current_unit(self, models: dict[int, int]) -> float:
        """mA a unit of Present/Goal Current, from the servos' model numbers (`p.CURRENT_MA_PER_UNIT`)."""
        unknown = {i: m for i, m in models.items() if m not in p.CURRENT_MA_PER_UNIT}
        if unknown:
            i, m = next(iter(unknown.items()))
            raise CommunicationError("hand", f"servo {i} on {self.config.port} is model {m}, whose current unit is not "
                                             f"known here (known: {sorted(p.CURRENT_MA_PER_UNIT)}): set "
                                             "[hand] current_ma_per_unit from its control table")
        units = {p.CURRENT_MA_PER_UNIT[m] for m in models.values()}
        if len(units) > 1:
            raise CommunicationError("hand", f"servos of different current units on {self.config.port}: {models}")
        return units.pop()

    # ---- the control-loop calls ---------------------------------------------------------
    def read(self) -> HandState:
        result = None
        for _ in range(1 + max(0, self.config.retries)):
            t_ns = self.clock.now_ns()  # the servos sample when the instruction reaches them
            result = self._reader.txPacket()
            if result == COMM_SUCCESS:
                self._override_timeout()
                result = self._sync_read_replies()
            if result == COMM_SUCCESS:
                return self._state(t_ns)
            self._require_answers(self.ids, "a sync read of present current, velocity and position")
        tries = 1 + max(0, self.config.retries)
        raise CommunicationError("hand", f"sync read on {self.config.port} failed on {tries} "
                                         f"{'try' if tries == 1 else 'tries'}: {self.packets.getTxRxResult(result)}")

    def _sync_read_replies(self) -> int:
        """Each servo's status packet of the sync read, in the order asked (GroupSyncRead.rxPacket
        drops their error byte): ServoHardwareError for those with the alert bit."""
        alerts = []
        for i in self.ids:
            data, result, error = self.packets.readRx(self.port, i, X.PRESENT_CURRENT_VELOCITY_POSITION.size)
            if result != COMM_SUCCESS:
                return result
            self._data[i] = bytes(data)
            if error & p.ERR_ALERT:
                alerts.append(i)
        self._raise_hardware_errors(alerts, "a sync read of present current, velocity and position")
        return COMM_SUCCESS

    def reboot(self, ids=None) -> None:
        """Reboot servos `ids` (all by default; the Protocol 2.0 REBOOT clears a hardware
        error: fix its cause first), wait until they answer, then set the hand up again as at
        open (torque off, mode, hold where it is, torque on, gains, current limit)."""
        ids = list(self.ids if ids is None else ids)
        send_reboots(self.packets, self.port, self.config.port, ids)
        deadline = time.monotonic() + REBOOT_WAIT_S
        while not all(self._answers(i) for i in ids) and time.monotonic() < deadline:
            time.sleep(0.05)
        self._alerts.difference_update(ids)
        self._configure()

    def _send(self, position: np.ndarray) -> None:
        if self.read_only:
            raise CommunicationError("hand", f"{self.config.port} was opened read-only (a dry run): no goal is sent")
        self._write_goal_ticks(self._ticks(position))

    def _close(self) -> None:
        try:
            if self.config.torque_off_on_close and not self.read_only:
                self._sync_write_all(X.TORQUE_ENABLE, 0)
        finally:
            self.port.closePort()

    # ---- conversions --------------------------------------------------------------------
    def _ticks(self, position: np.ndarray) -> np.ndarray:
        return np.round((position + self.config.zero_offset_rad) / p.POSITION_RAD_PER_TICK).astype(np.int64)

    def _state(self, t_ns: int) -> HandState:
        start = X.PRESENT_CURRENT_VELOCITY_POSITION.address

        def field(f: p.Field) -> np.ndarray:
            at = f.address - start
            raw = np.array([int.from_bytes(self._data[i][at:at + f.size], "little") for i in self.ids], dtype=np.int64)
            sign = 1 << (8 * f.size - 1)
            return (raw ^ sign) - sign  # two's complement of f.size bytes

        position = field(X.PRESENT_POSITION) * p.POSITION_RAD_PER_TICK - self.config.zero_offset_rad
        velocity = field(X.PRESENT_VELOCITY) * p.VELOCITY_RAD_S_PER_UNIT
        current = field(X.PRESENT_CURRENT) * self.current_ma_per_unit
        return HandState(t_ns, position, velocity, current.astype(np.float64))

    # ---- bus helpers --------------------------------------------------------------------
    def _write_goal_ticks(self, ticks: np.ndarray) -> None:
        self._sync_write(dict(zip(self.ids, ticks.tolist())), X.GOAL_POSITION)

    def _sync_write_all(self, f: p.Field, value: int) -> None:
        self._sync_write({i: value for i in self.ids}, f)

    def _sync_write(self, values: dict[int, int], f: p.Field) -> None:
        w = self._writer if f == X.GOAL_POSITION else GroupSyncWrite(self.port, self.packets, f.address, f.size)
        w.clearParam()
        for i, v in values.items():
            w.addParam(i, list(int(v).to_bytes(f.size, "little", signed=v < 0)))
        result = w.txPacket()
        if result != COMM_SUCCESS:
            raise CommunicationError("hand", f"sync write of address {f.address} on {self.config.port} failed: "
                                             f"{self.packets.getTxRxResult(result)}")

    def _override_timeout(self) -> None:
        """After an instruction is sent: wait `timeout_ms` for the answer, where set, instead of
        the SDK's estimate (for a USB adapter whose latency timer is slower than 16 ms)."""
        if self.config.timeout_ms > 0:
            self.port.setPacketTimeoutMillis(self.config.timeout_ms)

    def _exchange_read(self, servo_id: int, f: p.Field) -> tuple[int, int, int]:
        """READ one register: (value, SDK result, servo error)."""
        result = self.packets.readTx(self.port, servo_id, f.address, f.size)
        if result != COMM_SUCCESS:
            return 0, result, 0
        self._override_timeout()
        data, result, error = self.packets.readRx(self.port, servo_id, f.size)
        value = int.from_bytes(bytes(data), "little") if result == COMM_SUCCESS else 0
        return value, result, error

    def _read_register(self, servo_id: int, f: p.Field) -> int:
        value, result, error = self._exchange_read(servo_id, f)
        if result != COMM_SUCCESS:
            self._require_answers([servo_id], f"a read of address {f.address}")
            value, result, error = self._exchange_read(servo_id, f)  # it answers: one more try
        if result != COMM_SUCCESS:
            raise CommunicationError("hand", f"read of address {f.address} from servo {servo_id}: {self.packets.getTxRxResult(result)}")
        if error & ~p.ERR_ALERT:  # the alert bit is a hardware error, read from its own register
            raise CommunicationError("hand", f"servo {servo_id} reports {self.packets.getRxPacketError(error)}")
        return value

    def _raise_hardware_errors(self, ids: list[int], during: str) -> None:
        """ServoHardwareError naming `ids` (servos whose answers carried the alert bit) and
        the causes in their Hardware Error Status registers."""
        if not ids:
            return
        causes = {i: p.hardware_error_names(self._read_register(i, X.HARDWARE_ERROR_STATUS)) for i in ids}
        raise ServoHardwareError("hand", self.config.port, causes, [self.joint_names[self.ids.index(i)] for i in ids],
                                 during)

    def _answers(self, servo_id: int) -> bool:
        """Whether the servo answers a read of its model number, in one of PROBE_TRIES tries:
        one lost packet is line noise, not a dead servo. Keeps the model number it answers."""
        for _ in range(PROBE_TRIES):
            model, result, error = self._exchange_read(servo_id, X.MODEL_NUMBER)
            if result == COMM_SUCCESS:
                self.models[servo_id] = model
                if error & p.ERR_ALERT:
                    self._alerts.add(servo_id)
                return True
        return False

    def _require_answers(self, ids: list[int], during: str) -> None:
        """Raise ServoNotResponding naming those of `ids` that do not answer."""
        silent = [i for i in ids if not self._answers(i)]
        if silent:
            names = [self.joint_names[self.ids.index(i)] for i in silent]
            raise ServoNotResponding("hand", self.config.port, silent, names, during)


def send_reboots(packets, port, port_name: str, ids: list[int]) -> None:
    """The Protocol 2.0 REBOOT to each of `ids`; CommunicationError naming one that does not take it."""
    for i in ids:
        result, _ = packets.reboot(port, i)
        if result != COMM_SUCCESS:
            raise CommunicationError("hand", f"reboot of servo {i} on {port_name}: {packets.getTxRxResult(result)}")


def _open_bus(config: DynamixelHandConfig) -> PortHandler:
    """The hand's port at its baud rate, without setting the hand up."""
    port = PortHandler(config.port)
    try:
        opened = port.openPort() and port.setBaudRate(config.baud)
    except Exception as e:
        raise DeviceUnavailable("hand", f"cannot open {config.port} ({e})") from e
    if not opened:
        raise DeviceUnavailable("hand", f"cannot set {config.port} to {config.baud} baud")
    if config.timeout_ms > 0:
        port.setPacketTimeoutMillis(config.timeout_ms)
    return port


def reboot_servos(config: DynamixelHandConfig, ids: list[int]) -> None:
    """Reboot servos on the hand's bus without setting the hand up (`tacdex reboot-servos`:
    a hand whose servo is in a hardware error cannot be opened until it is rebooted)."""
    port = _open_bus(config)
    try:
        send_reboots(PacketHandler(PROTOCOL_VERSION), port, config.port, ids)
    finally:
        port.closePort()


def release_servos(config: DynamixelHandConfig, n_joints: int) -> None:
    """Torque off on every servo of the hand (`tacdex release-hand`): the hand goes limp,
    after a run that left it holding (the default at close)."""
    port = _open_bus(config)
    try:
        ids = list(config.ids) or list(range(n_joints))
        w = GroupSyncWrite(port, PacketHandler(PROTOCOL_VERSION), X.TORQUE_ENABLE.address, X.TORQUE_ENABLE.size)
        for i in ids:
            w.addParam(i, [0])
        if w.txPacket() != COMM_SUCCESS:
            raise CommunicationError("hand", f"torque off on {config.port} failed")
    finally:
        port.closePort()
