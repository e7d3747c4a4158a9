"""Pass the newest (agent/passing.py): a leaf drives past its newest lower id when that id lies
ahead of it, away from its start; the rule on hand-made poses and bearings, then in the
controller with exact oracle bearings."""

from __future__ import annotations

import math

import pytest

from agent.behaviours import Neighbour
from agent.controller import Controller
from agent.passing import outward_bearing, pass_newest
from common.messages import Observation
from common.radio import NominalRadio
from common.scenario import ControllerConfig

CONE = math.radians(60.0)
DT = 0.2
HEARD = 60  # ticks of steady reception before a new neighbour counts (agent/reception.py)


def test_outward_is_away_from_the_start_in_the_robot_frame() -> None:
    assert outward_bearing((10.0, 0.0, 0.0)) == pytest.approx(0.0)  # facing away from it
    assert outward_bearing((10.0, 0.0, math.pi / 2)) == pytest.approx(-math.pi / 2)  # on its right
    assert outward_bearing((0.0, -4.0, 0.0)) == pytest.approx(-math.pi / 2)
    assert outward_bearing((0.3, 0.2, 0.0)) is None  # at the start: no direction


@pytest.mark.parametrize(
    ("pose", "bearing", "passes"),
    [
        ((10.0, 0.0, 0.0), 0.3, True),  # ahead, outwards
        ((10.0, 0.0, 0.0), -0.9, True),  # 52 deg off: inside the 60 deg cone
        ((10.0, 0.0, 0.0), 1.1, False),  # 63 deg off
        ((10.0, 0.0, 0.0), math.pi, False),  # behind: already past it
        ((10.0, 0.0, math.pi), math.pi, True),  # facing the start, the newest behind the robot
        ((10.0, 0.0, math.pi), 0.0, False),
        ((0.2, 0.0, 0.0), 0.0, False),  # at the start
    ],
)
def test_passes_only_a_newest_inside_the_cone(
    pose: tuple[float, float, float], bearing: float, passes: bool
) -> None:
    force = pass_newest(pose, Neighbour(4, -60.0, bearing), CONE)
    assert (force is not None) == passes
    if force is not None:  # full speed straight at it: collision-avoidance takes it round
        assert force.angle == pytest.approx(math.atan2(math.sin(bearing), math.cos(bearing)))
        assert force.norm == pytest.approx(force.saturation)


def _config(cone: float | None, follow: bool = True) -> ControllerConfig:
    return ControllerConfig(
        exploration="anchored",
        anchor_disperse_from_lower=True,
        anchor_aggregate_to_lower=True,
        anchor_follow_newest=follow,
        anchor_pass_cone_deg=cone,
        anchor_release_s=0.0,
        c=2,
        rssi_smoothing=1.0,
        bearing="oracle",
        oracle_noise_deg=0.0,
    )


def _behaviour(cfg: ControllerConfig, heard: dict[int, float], bearings: dict[int, float]) -> str:
    """Robot 5's winning behaviour after it was carried 6 m along +x from its start."""
    ctl = Controller(cfg, robot_id=5, seed=1, dt=DT)
    rays = (2.0,) * 16
    for tick in range(HEARD + 5):
        odo = (0.1, 0.0, 0.0) if tick < 60 else (0.0, 0.0, 0.0)
        ctl.step(Observation(tick, tick * DT, odo, rays, 2.0, False, heard, bearings))
    assert ctl.exploration.homing is None and ctl.behaviour_set == "BS1"
    return ctl.behaviour


def test_a_robot_behind_its_newest_drives_past_it_and_one_beyond_it_rests() -> None:
    cfg = _config(60.0)
    s_a, s_d, _ = cfg.thresholds_dbm()
    rest = (s_a + s_d) / 2.0  # the paper's spacing: neither eq. 1 nor eq. 2 acts
    assert rest >= NominalRadio(p0_dbm=cfg.p0_dbm).threshold(cfg.anchor_link_m) + 2.0
    heard = {2: rest, 3: rest, 4: rest}
    behind = {2: math.pi, 3: 2.5, 4: -2.8}
    assert _behaviour(cfg, heard, behind) == "stop"  # past all of them: it rests
    assert _behaviour(cfg, heard, behind | {4: 0.2}) == "passing"  # 4 ahead: on past it
    assert _behaviour(cfg, heard, behind | {3: 0.2}) == "stop"  # 3 is not the newest
    # robot 7 heard at the floor may anchor to this one: it is not a leaf, so it holds
    floor = NominalRadio(p0_dbm=cfg.p0_dbm).threshold(cfg.anchor_link_m)
    assert _behaviour(cfg, heard | {7: floor + 0.5}, behind | {4: 0.2, 7: 2.0}) == "stop"
    # robot 7 heard below the floor is nobody's link: this one is still a leaf, and passes
    assert _behaviour(cfg, heard | {7: floor - 0.5}, behind | {4: 0.2, 7: 2.0}) == "passing"
    # off (the default), the robot behind its newest rests where eq. 2 let it stop
    assert _behaviour(_config(None), heard, behind | {4: 0.2}) == "stop"


def test_passing_ranks_above_dispersion_from_the_newest_it_approaches() -> None:
    cfg = _config(60.0)
    s_a, s_d, s_rw = cfg.thresholds_dbm()
    close = s_d + 4.0  # eq. 1 would push the robot back from it
    assert close < s_rw
    heard = {2: (s_a + s_d) / 2.0, 4: close}
    assert _behaviour(cfg, heard, {2: math.pi, 4: 0.1}) == "passing"
    assert _behaviour(cfg, heard, {2: math.pi, 4: math.pi / 2}) == "dispersion"  # beside it


def test_passing_needs_the_newest_to_be_followed() -> None:
    with pytest.raises(ValueError, match="anchor_pass_cone_deg needs"):
        _config(60.0, follow=False)
    with pytest.raises(ValueError, match="anchor_pass_cone_deg"):
        ControllerConfig(exploration="anchored", anchor_pass_cone_deg=120.0)  # above 90
