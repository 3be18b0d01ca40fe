"""PaXini sensors through the tacdex driver: one `tacdex_core.PortReader` per serial port
(a Rust thread that keeps the port open, decodes GEN2 streams or polls GEN3 modules,
stamps each block on CLOCK_MONOTONIC when its last byte arrives, and reconnects after a
pulled cable). The hand description's [driver] table says what each port carries: GEN2,
per port, the blocks of two fingers' pulp and tip; GEN3, one module per port, port i
feeding sensor i. The driver stamps on CLOCK_MONOTONIC, so this adapter runs on the real
rig's `MonotonicClock` only.

`read()` keeps the newest block of each sensor (less the tare's offset after `tare(frames)`). At open every pad the wiring names must send
a block within `start_timeout_s`; after that a port that reports a disconnect, or a pad
whose newest block is older than `stale_s` (one dead pad among live ones on its port
included), makes `read()` raise `DeviceUnavailable` naming the pad and its port: the control
loop must stop rather than act on old touch. A frame's `t_ns` is its *oldest* wired pad's
stamp, so a control loop's observation-age check sees the stalest pad."""
from __future__ import annotations

import time

import numpy as np
import tacdex_core

from .clock import MONOTONIC, Clock, MonotonicClock
from .configs import PaxiniTactileConfig
from .devices import TactileDevice
from .errors import CommunicationError, DeviceUnavailable, RigConfigError
from .states import TactileBlock, TactileFrame


class PaxiniTactile(TactileDevice):
    def __init__(self, config: PaxiniTactileConfig, hand: tacdex_core.Hand, clock: Clock = MONOTONIC,
                 reader=None):
        """`reader`: the PortReader class (a stand-in in tests; tacdex_core.PortReader by default)."""
        super().__init__(hand, clock)
        if not isinstance(clock, MonotonicClock):
            raise ValueError("PaXini blocks are stamped on CLOCK_MONOTONIC: the tactile adapter needs the MonotonicClock")
        wiring = hand.wiring
        self.config = config
        self.profile: str = wiring.profile
        index = {n: i for i, n in enumerate(self.sensor_names)}
        if self.profile == "gen2":
            # per port: [first pulp, first tip, second pulp, second tip] as sensor indices
            self.port_sensors = [[index[n] for n in names] for names in wiring.ports]
            wired = len(self.port_sensors)
        else:  # GEN3: port i polls the module of sensor i (the [driver] gen3 list, when given, fixes how many)
            wired = len(wiring.gen3) or None
            self.port_sensors = [[i] for i in range(min(len(config.ports), len(self.sensor_names)))]
        if (wired is not None and len(config.ports) != wired) or not 0 < len(config.ports) <= len(self.sensor_names):
            raise RigConfigError(f"[tactile] ports: hand {hand.name!r} ({self.profile}) is wired to "
                                 f"{wired or f'1..{len(self.sensor_names)}'} ports, the rig names "
                                 f"{len(config.ports)}: {list(config.ports)}")
        self._counts = np.zeros((hand.num_taxels, 3), dtype=np.int16)
        self._stamps = np.zeros(len(self.sensor_names), dtype=np.int64)
        self._opened_ns = clock.now_ns()
        self._port_last_ns = [0] * len(config.ports)
        self.wired = sorted({i for sensors in self.port_sensors for i in sensors})
        self._port_of = {i: port for port, sensors in enumerate(self.port_sensors) for i in sensors}
        open_reader = reader or tacdex_core.PortReader
        self._pending: list[TactileBlock] = []  # every block since the last read, in arrival order
        self.readers: list[tacdex_core.PortReader] = []
        try:
            for i, path in enumerate(config.ports):
                try:
                    self.readers.append(open_reader(path, self.profile, wiring.baud, i))
                except OSError as e:
                    raise DeviceUnavailable("tactile", f"cannot open PaXini port {path}: {e}") from e
            self._wait_for_every_pad()
            self._pending.clear()  # the start's blocks are not the first read's
        except BaseException:
            self._close()
            raise

    def _wait_for_every_pad(self) -> None:
        """Every wired pad sends a block within `start_timeout_s`, or DeviceUnavailable names those that did not."""
        if self.config.start_timeout_s <= 0:
            return
        deadline = time.monotonic() + self.config.start_timeout_s
        while True:
            self._take_blocks()
            silent = [i for i in self.wired if self._stamps[i] == 0]
            if not silent:
                return
            if time.monotonic() > deadline:
                raise DeviceUnavailable("tactile", "; ".join(
                    f"PaXini pad {self.sensor_names[i]!r} on {self.config.ports[self._port_of[i]]} sent nothing within "
                    f"{self.config.start_timeout_s:g} s of opening" for i in silent) + ": is its cable seated?")
            time.sleep(0.01)

    def _read(self) -> TactileFrame:
        self._take_blocks()
        for port, reader in enumerate(self.readers):
            self._check_alive(port, reader)
        self._check_pads()
        oldest = int(self._stamps[self.wired].min()) if self.wired else 0
        blocks, self._pending = tuple(self._pending), []
        return TactileFrame(oldest, self._counts.copy(), self._stamps.copy(), blocks)

    def _take_blocks(self) -> None:
        for port, reader in enumerate(self.readers):
            for block in reader.read(self.config.wait_s):
                sensor = self._sensor_of(port, block)
                counts, where = block.counts, self.taxel_slices[sensor]
                if counts.shape[0] != where.stop - where.start:
                    raise CommunicationError("tactile", f"PaXini port {self.config.ports[port]} sent {counts.shape[0]} "
                                                        f"taxels for {self.sensor_names[sensor]!r}, which the hand "
                                                        f"description gives {where.stop - where.start}")
                self._counts[where] = counts
                self._stamps[sensor] = block.mono_ns
                self._pending.append(TactileBlock(sensor, int(block.mono_ns), np.array(counts, np.int16)))
                self._port_last_ns[port] = max(self._port_last_ns[port], int(block.mono_ns))

    def _check_pads(self) -> None:
        """A pad whose newest block is older than `stale_s` (one dead pad on a live port)."""
        if self.config.stale_s <= 0:
            return
        now = self.clock.now_ns()
        stale = [(i, (now - (int(self._stamps[i]) or self._opened_ns)) / 1e9) for i in self.wired]
        stale = [(i, age) for i, age in stale if age > self.config.stale_s]
        if stale:
            raise DeviceUnavailable("tactile", "; ".join(
                f"PaXini pad {self.sensor_names[i]!r} on {self.config.ports[self._port_of[i]]}: its newest block is "
                f"{age:.2f} s old" for i, age in stale) + f" (stale_s = {self.config.stale_s}): is the pad connected?")

    def _sensor_of(self, port: int, block: tacdex_core.StampedBlock) -> int:
        sensors = self.port_sensors[port]
        if self.profile != "gen2":
            return sensors[0]
        return sensors[2 * int(block.group) + (1 if block.part == "tip" else 0)]

    def _check_alive(self, port: int, reader) -> None:
        path = self.config.ports[port]
        events = [e for e in reader.events() if e[0] in ("disconnect", "reconnect", "open")]
        if events and events[-1][0] == "disconnect":
            raise DeviceUnavailable("tactile", f"PaXini port {path} disconnected ({events[-1][1] or 'no detail'}): "
                                               "is the sensor cable plugged in? Touch stops at the last block")
        if self.config.stale_s > 0:
            last = self._port_last_ns[port] or self._opened_ns
            age_s = (self.clock.now_ns() - last) / 1e9
            if age_s > self.config.stale_s:
                names = [self.sensor_names[s] for s in self.port_sensors[port]]
                raise DeviceUnavailable("tactile", f"PaXini port {path} ({', '.join(names)}) sent nothing for "
                                                   f"{age_s:.2f} s (stale_s = {self.config.stale_s}): is its cable pulled?")

    def _close(self) -> None:
        for r in self.readers:
            r.close()
