"""The robot program's loop: read -> step -> write, with the safety rules of a real base.

- A repeated observation (same tick, the world resending after a lost command) gets the same
  command again without stepping the controller: lockstep stays deterministic.
- No observation for longer than ``stale_after_s`` (wall clock): command a stop, as a robot
  base does when its brain goes quiet; carry on when readings return.
- SIGINT/SIGTERM end the loop cleanly; the driver is closed on every way out.
"""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, replace

from agent.controller import Controller
from agent.driver import Driver
from common.messages import Command

TELEMETRY_EVERY_TICKS = 10


@dataclass
class RunnerStats:
    steps: int = 0
    repeats: int = 0
    stale_stops: int = 0
    rejected: int = 0


def install_signal_handlers(stop: threading.Event) -> None:
    def handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run(driver: Driver, stop: threading.Event, poll_s: float = 0.1) -> RunnerStats:
    stats = RunnerStats()
    try:
        assignment = driver.open()
        controller = Controller(
            assignment.controller, assignment.robot_id, assignment.seed, assignment.dt
        )
        stale_after = assignment.controller.stale_after_s
        last_tick = -1
        last_cmd: Command | None = None
        last_set = ""
        last_seen = time.monotonic()
        stopped = False
        while not stop.is_set():
            obs = driver.read(poll_s)
            if obs is None:
                if not stopped and time.monotonic() - last_seen > stale_after:
                    driver.write(Command(assignment.robot_id, max(last_tick, 0), 0.0, 0.0))
                    stats.stale_stops += 1
                    stopped = True
                continue
            last_seen, stopped = time.monotonic(), False
            if obs.tick == last_tick and last_cmd is not None:
                driver.write(last_cmd)
                stats.repeats += 1
                continue
            if obs.tick < last_tick:  # the world restarted: start over from its clock
                controller = Controller(
                    assignment.controller, assignment.robot_id, assignment.seed, assignment.dt
                )
            cmd = controller.step(obs)
            # Telemetry goes first: the world then has tick k's behaviour set when cmd k arrives.
            if controller.behaviour_set != last_set or obs.tick % TELEMETRY_EVERY_TICKS == 0:
                driver.publish(replace(controller.telemetry(), rejected=driver.rejected))
                last_set = controller.behaviour_set
            driver.write(cmd)
            last_tick, last_cmd = obs.tick, cmd
            stats.steps += 1
    finally:
        stats.rejected = driver.rejected
        driver.close()
    return stats
