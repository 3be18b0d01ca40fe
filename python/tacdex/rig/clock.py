"""The one clock of a rig. Every reading and every command is stamped from it, in integer
nanoseconds, so streams from different components can be put side by side.

A real rig runs on `MonotonicClock` (CLOCK_MONOTONIC: the PaXini driver stamps its blocks
with the same clock in Rust). The simulator runs on `tacdex.rig.sim.SimClock`, whose time
advances by stepping physics. A control loop waits with `clock.sleep_until(deadline)`
rather than `time.sleep`, and so runs unchanged on both."""
from __future__ import annotations

import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    def now_ns(self) -> int:
        """Current time, ns; never decreases."""

    def sleep_until(self, t_ns: int) -> None:
        """Return once `now_ns() >= t_ns` (at once if it already is)."""


class MonotonicClock:
    """Wall-independent host time (`time.monotonic_ns`, CLOCK_MONOTONIC on Linux)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, t_ns: int) -> None:
        wait = t_ns - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait / 1e9)

    def __repr__(self) -> str:
        return "MonotonicClock()"


#: The clock real adapters use unless given another.
MONOTONIC = MonotonicClock()


class Pacer:
    """Ticks at a fixed period on a rig's clock: `wait()` sleeps until the next tick and
    returns how late the loop was for it (ns, 0 when on time). A loop that overran its
    period skips the missed ticks: its next step starts one full period after the late one
    ended, never at once, so two commands are never closer than a period (a burst of
    commands to catch up is what a servo loop must never see)."""

    def __init__(self, clock: Clock, hz: float):
        if not hz > 0:
            raise ValueError(f"a control rate must be > 0 Hz, got {hz}")
        self.clock = clock
        self.period_ns = int(round(1e9 / hz))
        self.restart()

    def restart(self) -> None:
        self.next_ns = self.clock.now_ns() + self.period_ns

    def wait(self) -> int:
        now = self.clock.now_ns()
        late = max(0, now - self.next_ns)
        if late:
            self.next_ns = now + self.period_ns
        self.clock.sleep_until(self.next_ns)
        self.next_ns += self.period_ns
        return late
