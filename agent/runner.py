"""The robot program's loop: read -> step -> write, with the safety rules of a real base.

- A repeated observation (same tick, the world resending after a lost command) gets the same
  command again without stepping the controller: lockstep stays deterministic.
- No observation for longer than ``stale_after_s`` (wall clock): command a stop, as a robot
  base does when its brain goes quiet; carry on when readings return. The stop carries the
  last tick this robot *answered*, never one it has not: a lockstep world keeps the first
  command per tick, and a stop sent before the first reading (tick 0 then) but delivered late,
  after a lossy link held it, was taken as the robot's answer for tick 0: another run. Before
  its first answer the robot has never been told to move, so there is nothing to stop. A
  watchdog thread does this, so a driver may block in ``read()`` as long as it likes (the sim
  driver blocks in zenoh's ``recv()``, which has no timeout: one thread hand-off less a tick).
- The world's clock going back to tick 0 is a new run: the controller starts over. Going back
  to a later tick is a world resumed from its checkpoint: the controller carries on.
- A driver whose ``ended`` attribute is set (the sim driver: the world's Control, a ``--fail``
  or the run's end) ends the loop at its next empty read.
- SIGINT/SIGTERM end the loop promptly (the watchdog interrupts a blocked read); the driver
  is closed on every way out.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

from agent.controller import Controller
from agent.driver import Driver
from common.messages import Command, Observation

TELEMETRY_EVERY_TICKS = 10


@dataclass
class RunnerStats:
    steps: int = 0
    repeats: int = 0
    stale_stops: int = 0
    rejected: int = 0
    clock_resets: int = 0  # the world's clock went back to tick 0: a new run


@runtime_checkable
class Interruptible(Protocol):
    """A driver whose ``read(None)`` blocks until a reading arrives or ``interrupt()``."""

    def read(self, timeout: float | None) -> Observation | None: ...

    def interrupt(self) -> None: ...


class StaleGuard:
    """The watchdog: a zero-velocity command once readings are ``stale_after_s`` old, and the
    driver's ``interrupt()`` once a stop is requested (a blocked read would not see it)."""

    def __init__(
        self,
        driver: Driver,
        robot_id: int,
        stale_after_s: float,
        stop: threading.Event,
        stats: RunnerStats,
    ) -> None:
        self._driver = driver
        self._robot = robot_id
        self._stale = stale_after_s
        self._every = min(0.1, stale_after_s / 5)
        self._stop = stop
        self._stats = stats
        self._lock = threading.Lock()  # a stop and a fresh command never cross on the wire
        self._last_seen = time.monotonic()
        self._answered: int | None = None  # the last tick this robot sent a command for
        self._stopped = False
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="stale-guard", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def saw(self) -> None:
        """A reading arrived (readings are back, if they had stopped)."""
        with self._lock:
            self._last_seen, self._stopped = time.monotonic(), False

    def answered(self, tick: int) -> None:
        """The robot's command for ``tick`` is written: a stop from now on carries that tick."""
        with self._lock:
            self._answered = tick

    def _watch(self) -> None:
        while not self._done.wait(self._every):
            if self._stop.is_set():
                if isinstance(self._driver, Interruptible):
                    self._driver.interrupt()
                return
            with self._lock:
                if self._stopped or time.monotonic() - self._last_seen <= self._stale:
                    continue
                self._stopped = True
                if self._answered is None:  # never told to move: nothing to stop
                    continue
                try:
                    self._driver.write(Command(self._robot, self._answered, 0.0, 0.0))
                except Exception:  # the driver is closing under us: nothing left to stop
                    return
                self._stats.stale_stops += 1

    def close(self) -> None:
        self._done.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)


def _reader(driver: Driver, poll_s: float) -> Callable[[], Observation | None]:
    """Blocking reads for a driver that can be interrupted (the guard ends them), else polled."""
    if isinstance(driver, Interruptible):
        blocking = driver
        return lambda: blocking.read(None)
    return lambda: driver.read(poll_s)


def run(driver: Driver, stop: threading.Event, poll_s: float = 0.1) -> RunnerStats:
    stats = RunnerStats()
    guard: StaleGuard | None = None
    try:
        assignment = driver.open()
        controller = Controller(
            assignment.controller, assignment.robot_id, assignment.seed, assignment.dt
        )
        guard = StaleGuard(
            driver, assignment.robot_id, assignment.controller.stale_after_s, stop, stats
        )
        guard.start()
        read = _reader(driver, poll_s)
        last_tick = -1
        last_cmd: Command | None = None
        last_set = ""
        while not stop.is_set():
            obs = read()
            if obs is None:
                if getattr(driver, "ended", None) is not None:
                    break
                continue
            guard.saw()
            if obs.tick == last_tick and last_cmd is not None:
                driver.write(last_cmd)
                stats.repeats += 1
                continue
            if obs.tick == 0 and last_tick > 0:  # a new run: start over from its clock
                controller = Controller(
                    assignment.controller, assignment.robot_id, assignment.seed, assignment.dt
                )
                stats.clock_resets += 1
            cmd = controller.step(obs)
            # Telemetry goes first: the world then has tick k's behaviour set when cmd k arrives.
            if controller.behaviour_set != last_set or obs.tick % TELEMETRY_EVERY_TICKS == 0:
                driver.publish(replace(controller.telemetry(), rejected=driver.rejected))
                last_set = controller.behaviour_set
            driver.write(cmd)
            guard.answered(obs.tick)
            last_tick, last_cmd = obs.tick, cmd
            stats.steps += 1
    finally:
        if guard is not None:
            guard.close()
        stats.rejected = driver.rejected
        driver.close()
    return stats
