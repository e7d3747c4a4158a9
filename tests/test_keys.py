"""Every key expression comes from common/keys.py (DESIGN section 6), inside the run's
namespace where it belongs to a run (issue 17)."""

from __future__ import annotations

import re
from pathlib import Path

from common import keys

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agent", "common", "relayswarm", "worldserver")
# a string that starts a key expression: "relayswarm/<something>/..." or built on keys.PREFIX
KEY_LITERAL = re.compile(r"""(["'])relayswarm/[^"'\s]*/|keys\.PREFIX|\{PREFIX\}""")


def test_no_key_expression_is_built_outside_common_keys() -> None:
    offenders = []
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            if path == ROOT / "common" / "keys.py":
                continue
            for n, line in enumerate(path.read_text().splitlines(), start=1):
                if KEY_LITERAL.search(line):
                    offenders.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert offenders == [], "\n".join(offenders)


def test_run_keys_are_inside_the_run_namespace() -> None:
    run = "r1"
    inside = [
        keys.sensors(run, 3),
        keys.cmd(run, 3),
        keys.telemetry(run, 3),
        keys.alive(run, 3),
        keys.control(run, 3),
        keys.world_state(run),
        keys.world_claim(run),
        keys.world_claim_robot(run, 3),
        keys.world_alive(run),
        keys.all_sensors(run),
        keys.all_control(run),
        keys.all_cmds(run),
        keys.all_telemetry(run),
        keys.all_alive(run),
    ]
    assert all(k.startswith(f"relayswarm/{run}/") for k in inside), inside
    assert keys.everything(run) == "relayswarm/r1/**"
    assert keys.robot_id_of(keys.control(run, 3)) == 3


def test_the_driver_ownership_key_belongs_to_the_robot_and_is_one_chunk() -> None:
    """A hardware driver's token names the robot (its cmd_vel key), not a run."""
    owner = keys.driver_owner("robot7/cmd_vel")
    assert owner == "relayswarm/driver/robot7_cmd_vel"
    assert keys.driver_owner("0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_ab*$?#") == (
        "relayswarm/driver/0_cmd_vel_geometry_msgs__msg__dds___Twist__RIHS01_ab____"
    )
