"""Every zenoh key expression relayswarm uses, built in one place (DESIGN section 6, a contract).

Robots are numbered 1..N; the ground station is node 0 and has no keys of its own.
"""

from __future__ import annotations

import re

PREFIX = "relayswarm"
_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def check_run_id(run_id: str) -> str:
    if not _RUN_ID.match(run_id):
        raise ValueError(
            f"run id {run_id!r} must be 1-64 characters of letters, digits, '_', '.' or '-'"
        )
    return run_id


def sensors(run: str, robot_id: int) -> str:
    """World -> that robot only."""
    return f"{PREFIX}/{run}/robot/{robot_id}/sensors"


def cmd(run: str, robot_id: int) -> str:
    """Robot -> world."""
    return f"{PREFIX}/{run}/robot/{robot_id}/cmd"


def telemetry(run: str, robot_id: int) -> str:
    """Robot -> observers; never read by robots."""
    return f"{PREFIX}/{run}/robot/{robot_id}/telemetry"


def alive(run: str, robot_id: int) -> str:
    """Liveliness token a robot holds while its process lives."""
    return f"{PREFIX}/{run}/robot/{robot_id}/alive"


def control(run: str, robot_id: int) -> str:
    """World -> that robot only: its end of life (a `--fail`) or the run's end."""
    return f"{PREFIX}/{run}/robot/{robot_id}/control"


def world_state(run: str) -> str:
    """World -> observers."""
    return f"{PREFIX}/{run}/world/state"


def world_claim(run: str) -> str:
    """Queryable where an agent without an id claims any free one (insecure runs only)."""
    return f"{PREFIX}/{run}/world/claim"


def world_claim_robot(run: str, robot_id: int) -> str:
    """Queryable where an agent claims robot K itself.

    One key per robot because zenoh's access control sees keys, never query parameters: only
    robot K's certificate may query this key, so no robot can claim (and lock out) another's id.
    """
    return f"{PREFIX}/{run}/world/claim/{robot_id}"


def world_claims(run: str) -> str:
    """Every robot's claim key: the world serves them all with one queryable."""
    return f"{PREFIX}/{run}/world/claim/*"


def claim_robot_id_of(key: str) -> int | None:
    """K in `relayswarm/<run>/world/claim/K`, or None if the key is not of that form."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[2:4] != ["world", "claim"]:
        return None
    if not parts[4].isascii() or not parts[4].isdigit():
        return None
    value = int(parts[4])
    return value if value >= 1 and parts[4] == str(value) else None


def all_sensors(run: str) -> str:
    return f"{PREFIX}/{run}/robot/*/sensors"


def all_control(run: str) -> str:
    return f"{PREFIX}/{run}/robot/*/control"


def everything(run: str) -> str:
    """Every key of one run."""
    return f"{PREFIX}/{run}/**"


def all_cmds(run: str) -> str:
    return f"{PREFIX}/{run}/robot/*/cmd"


def all_telemetry(run: str) -> str:
    return f"{PREFIX}/{run}/robot/*/telemetry"


def all_alive(run: str) -> str:
    return f"{PREFIX}/{run}/robot/*/alive"


def robot_id_of(key: str) -> int | None:
    """The robot id in `relayswarm/<run>/robot/<id>/...`, or None if the key is not of that form."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[2] != "robot":
        return None
    try:
        value = int(parts[3])
    except ValueError:
        return None
    # only the canonical spelling: int() also takes "٣", " 3", "+3", "0_3", "03"
    return value if value >= 1 and parts[3] == str(value) else None


def world_alive(run: str) -> str:
    """Liveliness token the world server holds while it is up."""
    return f"{PREFIX}/{run}/world/alive"


def driver_owner(topic: str) -> str:
    """Liveliness token a hardware driver holds while it drives the robot behind ``topic``.

    It belongs to the robot (its ROS ``cmd_vel`` key), not to a run: one agent per robot, whatever
    run it is in. The topic's other characters become ``_`` (a key chunk takes no ``*$?#/``).
    """
    return f"{PREFIX}/driver/" + re.sub(r"[^A-Za-z0-9_-]", "_", topic)
