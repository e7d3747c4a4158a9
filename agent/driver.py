"""The boundary between the robot program and whatever it runs on (DESIGN section 2).

The controller never knows whether its driver is the simulator or hardware. A driver owns
the robot's sensors and motors; the runner's loop is ``read -> step -> write``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from common.messages import Command, Observation, Telemetry
from common.scenario import ControllerConfig


@dataclass(frozen=True)
class Assignment:
    """Who this robot is and how it should behave, known once the driver is open."""

    robot_id: int
    seed: int
    dt: float
    controller: ControllerConfig


class Driver(Protocol):
    def open(self) -> Assignment:
        """Acquire the robot (sessions, ids, devices); after this, read/write may be called."""
        ...

    def read(self, timeout: float) -> Observation | None:
        """The next observation, or None when none arrived within timeout seconds."""
        ...

    def write(self, command: Command) -> None: ...

    def publish(self, telemetry: Telemetry) -> None: ...

    @property
    def rejected(self) -> int:
        """Malformed or unexpected payloads received and dropped so far."""
        ...

    def close(self) -> None:
        """Stop the motors and release everything; safe to call twice."""
        ...
