"""Id-ordered anchoring (agent/anchoring.py) and link margins (agent/link_margin.py).

Hand-made observations: RSSI maps keyed by neighbour id, odometry increments. Closed-loop parts
drive a unicycle whose RSSI comes from the true distance, as in tests/test_tether.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.anchoring import Anchoring, Retreat
from agent.behaviours import Neighbour
from agent.controller import Controller
from agent.link_margin import MIN_READINGS, LinkMargins
from agent.motion import to_velocity
from agent.reception import Reception
from common.messages import Observation
from common.radio import NominalRadio
from common.scenario import ControllerConfig

DT = 0.2
CFG = ControllerConfig(exploration="anchored", anchor_margin_sigmas=1.5, anchor_margin_min_db=1.0)
RADIO = NominalRadio(p0_dbm=CFG.p0_dbm)
FLOOR = RADIO.threshold(CFG.anchor_link_m)
STILL = (0.0, 0.0, 0.0)
HEARD = 60  # ticks of steady reception before a new neighbour counts (agent/reception.py)


def feed(a: Anchoring, heard: dict[int, float], ticks: int = 1, in_bs2: bool = False) -> bool:
    ended = False
    for _ in range(ticks):
        ended = a.observe(STILL, heard, in_bs2=in_bs2, rssi=heard) or ended
    return ended


# ------------------------------------------------------------------ link margins


def test_margin_follows_each_links_own_spread() -> None:
    m = LinkMargins(CFG)
    rng = np.random.default_rng(1)
    for _ in range(400):
        readings = {1: -60.0 + rng.normal(0.0, 0.5), 2: -60.0 + rng.normal(0.0, 4.0)}
        m.hear(readings, readings)
    assert m.sigma(1) == pytest.approx(0.5, rel=0.35)
    assert m.sigma(2) == pytest.approx(4.0, rel=0.35)
    a = CFG.rssi_smoothing
    standard_error = math.sqrt(a / (2.0 - a))  # of the smoothed RSSI, per raw sigma
    assert m.margin(1) == CFG.anchor_margin_min_db  # 1.5 x 0.17 dB < the 1 dB floor
    assert m.margin(2) == pytest.approx(1.5 * standard_error * m.sigma(2))


def test_margin_uses_the_prior_until_heard_enough_and_forgets_the_departed() -> None:
    m = LinkMargins(CFG)
    for _ in range(MIN_READINGS - 1):
        m.hear({3: -50.0}, {3: -50.0})
    assert m.sigma(3) == CFG.rssi_sigma_db
    m.hear({3: -50.0}, {3: -50.0})
    assert m.sigma(3) < CFG.rssi_sigma_db
    m.hear({}, {})  # no longer a neighbour
    assert m.sigma(3) == CFG.rssi_sigma_db


# ------------------------------------------------------------------ the anchor rule


def test_only_lower_ids_anchor() -> None:
    a = Anchoring(CFG, robot_id=5, dt=DT)
    strong = FLOOR + 15.0
    feed(a, {6: strong, 9: strong})  # higher ids only: a lower-id robot never waits for them
    assert a.anchors == () and a.homing is Retreat.LOST
    a = Anchoring(CFG, robot_id=5, dt=DT)
    feed(a, {4: strong, 6: strong}, ticks=HEARD)
    assert a.anchors == (4,) and a.homing is None
    a = Anchoring(CFG, robot_id=1, dt=DT)
    feed(a, {0: strong, 2: strong, 3: strong}, ticks=HEARD)  # the base: robot 1's only anchor
    assert a.anchors == (0,)


def test_weak_lower_link_starts_a_retreat_that_ends_above_the_hysteresis() -> None:
    a = Anchoring(CFG, robot_id=3, dt=DT)
    margin = LinkMargins(CFG).margin(1)  # the prior's margin, before any reading
    a.reception.share[1] = 1.0  # heard on every tick so far: the RSSI alone decides here
    feed(a, {1: FLOOR + margin + 0.1}, ticks=3)
    assert a.homing is None and a.may_explore()
    assert feed(a, {1: FLOOR + margin - 0.1}, in_bs2=True)  # BS2 is ended at once
    assert a.homing is Retreat.WEAK and not a.may_explore()
    feed(a, {1: FLOOR + margin + 0.5})  # back above floor + margin, not above the hysteresis
    assert a.homing is Retreat.WEAK
    feed(a, {1: FLOOR + margin + CFG.anchor_hysteresis_db + 0.1})
    assert a.homing is None


def test_a_vanished_anchor_is_replaced_by_another_lower_id() -> None:
    a = Anchoring(CFG, robot_id=7, dt=DT)
    strong = FLOOR + 12.0
    feed(a, {2: strong, 4: strong}, ticks=HEARD)
    assert a.anchors == (2, 4)
    feed(a, {4: strong})  # robot 2 died: it is no longer in the smoothed map
    assert a.anchors == (4,) and a.homing is None
    feed(a, {8: strong})  # 4 gone too, only a higher id is left: walk back
    assert a.homing is Retreat.LOST


def test_redundancy_keeps_bs2_for_robots_with_a_spare_path() -> None:
    cfg = CFG.model_copy(update={"anchor_redundancy": 2})
    a = Anchoring(cfg, robot_id=6, dt=DT)
    strong = FLOOR + 12.0
    feed(a, {3: strong, 9: strong}, ticks=HEARD)
    assert a.homing is None and not a.may_explore()  # anchored, but one path only
    feed(a, {3: strong, 5: strong}, ticks=HEARD)
    assert a.may_explore()


def test_two_links_a_robot_with_one_anchor_retreats_until_it_has_two() -> None:
    cfg = CFG.model_copy(update={"anchor_links": 2})
    strong = FLOOR + 12.0
    a = Anchoring(cfg, robot_id=6, dt=DT)
    feed(a, {3: strong, 9: strong}, ticks=HEARD)  # one lower id: a single point of failure
    assert a.anchors == (3,) and a.homing is Retreat.WEAK
    feed(a, {3: strong, 5: strong, 9: strong}, ticks=HEARD)
    assert a.anchors == (3, 5) and a.homing is None
    feed(a, {5: strong, 9: strong})  # robot 3 vanished: one anchor left, walk back
    assert a.homing is Retreat.WEAK
    one = Anchoring(cfg, robot_id=1, dt=DT)  # robot 1 has one lower id, the base: it needs one
    feed(one, {0: strong, 4: strong}, ticks=HEARD)
    assert one.anchors == (0,) and one.homing is None
    default = Anchoring(CFG, robot_id=6, dt=DT)  # one link, as before
    feed(default, {3: strong, 9: strong}, ticks=HEARD)
    assert default.homing is None


def test_slow_retreat_while_still_linked_full_speed_once_cut_off() -> None:
    cfg = CFG.model_copy(update={"anchor_retreat_speed": 0.5})
    a = Anchoring(cfg, robot_id=4, dt=DT)
    for _ in range(HEARD):  # drive 6 m out with a strong anchor: a trail to walk back
        a.observe((0.1, 0.0, 0.0), {2: FLOOR + 12.0}, in_bs2=False, rssi={2: FLOOR + 12.0})
    thin = FLOOR + 0.5  # above the floor, below floor + margin (at least 1 dB)
    feed(a, {2: thin}, ticks=5)
    assert a.homing is Retreat.WEAK and a.linked()
    v = a.direction()
    assert v is not None and v.norm == pytest.approx(0.5)
    assert to_velocity(v, cfg).linear <= 0.5 * cfg.max_speed_mps
    feed(a, {2: FLOOR - 4.0}, ticks=5)  # the anchor is gone below the floor: hurry
    assert a.homing is Retreat.WEAK and not a.linked()
    v = a.direction()
    assert v is not None and v.norm == pytest.approx(1.0)
    default = Anchoring(CFG, robot_id=4, dt=DT)  # the default walks back at full speed
    for _ in range(HEARD):
        default.observe((0.1, 0.0, 0.0), {2: FLOOR + 12.0}, in_bs2=False, rssi={2: FLOOR + 12.0})
    feed(default, {2: thin}, ticks=5)
    v = default.direction()
    assert default.homing is Retreat.WEAK and v is not None and v.norm == pytest.approx(1.0)


def test_after_the_trail_it_steers_at_the_strongest_lower_id() -> None:
    a = Anchoring(CFG, robot_id=4, dt=DT)
    feed(a, {2: FLOOR - 1.0, 3: FLOOR - 3.0, 5: FLOOR + 9.0})
    assert a.homing is Retreat.WEAK
    neighbours = [
        Neighbour(2, FLOOR - 1.0, math.pi / 2),
        Neighbour(3, FLOOR - 3.0, 0.0),
        Neighbour(5, FLOOR + 9.0, math.pi),
    ]
    v = a.direction(neighbours)  # the trail is one crumb where it stands: walked back already
    assert v is not None and v.angle == pytest.approx(math.pi / 2)


def test_paper_mode_is_untouched() -> None:
    a = Anchoring(ControllerConfig(), robot_id=3, dt=DT)
    assert not feed(a, {9: FLOOR - 20.0}, in_bs2=True)
    assert a.homing is None and a.may_explore()


# ------------------------------------------------------------------ closed loop


class Unicycle:
    def __init__(self, x: float, y: float, theta: float = 0.0) -> None:
        self.x, self.y, self.theta = x, y, theta

    def drive(self, linear: float, angular: float) -> tuple[float, float, float]:
        self.x += math.cos(self.theta) * linear * DT
        self.y += math.sin(self.theta) * linear * DT
        self.theta += angular * DT
        return (linear * DT, 0.0, angular * DT)


def test_a_robot_driving_away_turns_back_before_its_only_anchor_link_breaks() -> None:
    """Driven straight away from its anchor (as dispersion or wall-following might)."""
    anchor = (0.0, 0.0)
    robot = Unicycle(5.0, 0.0)
    a = Anchoring(CFG, robot_id=2, dt=DT)
    rng = np.random.default_rng(3)
    farthest = 0.0
    retreats = 0
    for _ in range(3000):
        d = math.hypot(robot.x - anchor[0], robot.y - anchor[1])
        raw = {1: RADIO.threshold(d) + float(rng.normal(0.0, 2.0))}
        was = a.homing
        a.observe(robot.drive(0.0, 0.0), raw, in_bs2=False, rssi=raw)
        retreats += was is None and a.homing is not None
        v = a.direction()
        if v is None:
            odo = robot.drive(CFG.max_speed_mps, 0.0)  # away from the anchor, along +x
        else:
            cmd = to_velocity(v, CFG)
            odo = robot.drive(cmd.linear, cmd.angular)
        a.trail.move(*odo)
        farthest = max(farthest, math.hypot(robot.x, robot.y))
    assert retreats >= 3  # it kept trying and kept being turned back
    assert RADIO.threshold(farthest) > FLOOR  # the mean link never fell below the floor


def test_controller_in_anchored_mode_homes_when_its_anchor_fades() -> None:
    cfg = ControllerConfig(exploration="anchored", anchor_release_s=0.0)  # no wait to leave
    ctl = Controller(cfg, robot_id=3, seed=1, dt=DT)
    far = FLOOR + 1.0  # below floor + the prior's 2 dB margin (2 x 3 dB x sqrt(0.2 / 1.8))
    rays = (2.0,) * 16
    for tick in range(5):
        obs = Observation(tick, tick * DT, (0.1, 0.0, 0.0), rays, 2.0, False, {1: far, 5: -45.0})
        ctl.step(obs)
    assert ctl.behaviour == "homing"


# ------------------------------------------------------------------ staggered release


def _first_move_tick(robot_id: int, cfg: ControllerConfig, ticks: int = 400) -> int | None:
    """The first tick on which a robot crowded by close neighbours commands any motion."""
    ctl = Controller(cfg, robot_id, seed=3, dt=DT)
    rays = (2.0,) * 16
    for tick in range(ticks):
        crowd = {0: -45.0, 7: -44.0, 9: -43.0}  # all far closer than S_d: dispersion wants out
        cmd = ctl.step(Observation(tick, tick * DT, STILL, rays, 2.0, False, crowd))
        if cmd.linear != 0.0 or cmd.angular != 0.0:
            return tick
        assert ctl.behaviour == "wait"
    return None


def test_robot_k_holds_until_k_minus_1_release_intervals_have_passed() -> None:
    cfg = CFG.model_copy(update={"anchor_release_s": 10.0})
    assert _first_move_tick(1, cfg) == 0
    assert _first_move_tick(4, cfg) == round(30.0 / DT)  # leaves at (4 - 1) x 10 s
    assert _first_move_tick(30, cfg) is None  # 290 s: not within these 80 s


def test_release_is_anchored_only_and_zero_releases_everyone_at_once() -> None:
    assert _first_move_tick(4, CFG.model_copy(update={"anchor_release_s": 0.0})) == 0
    paper = ControllerConfig(exploration="paper", anchor_release_s=10.0)
    assert _first_move_tick(4, paper) == 0


# ------------------------------------------------------------------ censored readings


def _censored_link(a: Anchoring, mean: float, ticks: int, seed: int = 4) -> tuple[int, float]:
    """Feed readings of a link (true mean ``mean``, 2 dB per reading) as a receiver delivers them:
    only those at or above the floor (the sensitivity), the neighbour forgotten after 3 quiet
    ticks and restarted from its next reading, as agent/neighbours.py does. Returns the ticks
    on which the robot counted the link as an anchor, and the highest smoothed RSSI it held."""
    rng = np.random.default_rng(seed)
    smoothed: float | None = None
    quiet, anchored, top = 0, 0, -math.inf
    for _ in range(ticks):
        reading = mean + float(rng.normal(0.0, 2.0))
        raw = {1: reading} if reading >= FLOOR else {}
        if raw:
            alpha = CFG.rssi_smoothing
            smoothed = reading if smoothed is None else (1 - alpha) * smoothed + alpha * reading
            quiet = 0
        else:
            quiet += 1
            if quiet > CFG.neighbour_timeout_ticks:
                smoothed = None
        heard = {1: smoothed} if smoothed is not None else {}
        a.observe(STILL, heard, in_bs2=False, rssi=raw)
        anchored += a.anchors == (1,)
        top = max(top, smoothed if smoothed is not None else -math.inf)
    return anchored, top


def test_a_link_below_sensitivity_never_anchors_though_its_rssi_says_it_might() -> None:
    a = Anchoring(CFG, robot_id=2, dt=DT)
    anchored, top = _censored_link(a, mean=FLOOR - 3.0, ticks=3000)
    assert top > FLOOR + a.margins.margin(1) + CFG.anchor_hysteresis_db  # the RSSI alone lies
    assert anchored == 0
    assert a.reception.share.get(1, 0.0) < 0.2  # heard on about 7 % of ticks


def test_a_link_well_above_sensitivity_anchors_within_a_few_seconds() -> None:
    a = Anchoring(CFG, robot_id=2, dt=DT)
    anchored, _ = _censored_link(a, mean=FLOOR + 6.0, ticks=300)
    assert anchored >= 300 - 40  # 20 ticks (4 s) of steady reception, then always


def test_reception_share_measures_the_link_behind_the_censoring() -> None:
    """The share heard estimates Phi((mu - s) / sigma), so the level estimates mu."""
    rng = np.random.default_rng(9)
    rec = Reception(CFG, FLOOR)
    levels = []
    for tick in range(6000):
        reading = FLOOR - 1.0 + float(rng.normal(0.0, CFG.rssi_sigma_db))
        rec.hear([1] if reading >= FLOOR else [])
        if tick > 200 and 1 in rec.share:
            levels.append(rec.level(1, smoothed=FLOOR + 5.0))  # the RSSI says far above
    assert np.median(levels) == pytest.approx(FLOOR - 1.0, abs=0.5)


# ------------------------------------------------------------------ dispersion from lower ids


def test_dispersion_from_lower_ids_only_ignores_a_close_follower() -> None:
    cfg = CFG.model_copy(update={"anchor_disperse_from_lower": True, "anchor_release_s": 0.0})
    s_a, s_d, _ = cfg.thresholds_dbm()
    rays = (2.0,) * 16

    def behaviour(robot_id: int, heard: dict[int, float]) -> str:
        ctl = Controller(cfg, robot_id=robot_id, seed=1, dt=DT)
        for tick in range(HEARD):
            ctl.step(Observation(tick, tick * DT, STILL, rays, 2.0, False, heard))
        return ctl.behaviour

    close = s_d + 6.0  # well inside S_d, not too close for random-walk
    anchor = s_a + 0.2  # between S_a and S_d: neither force acts on it
    assert behaviour(5, {2: anchor, 9: close}) == "stop"  # 9 follows 5: 5 stays
    assert behaviour(9, {2: anchor, 5: close}) == "dispersion"  # 5 came before 9: 9 moves off
    paper_rule = Controller(CFG.model_copy(update={"anchor_release_s": 0.0}), 5, seed=1, dt=DT)
    for tick in range(HEARD):
        paper_rule.step(
            Observation(tick, tick * DT, STILL, rays, 2.0, False, {2: anchor, 9: close})
        )
    assert paper_rule.behaviour == "dispersion"  # without the option, eq. 1 over everyone


def test_aggregation_to_lower_ids_only_is_not_drawn_by_a_far_follower() -> None:
    cfg = CFG.model_copy(update={"anchor_aggregate_to_lower": True, "anchor_release_s": 0.0})
    s_a = cfg.thresholds_dbm()[0]
    rays = (2.0,) * 16

    def behaviour(config: ControllerConfig, robot_id: int, heard: dict[int, float]) -> str:
        ctl = Controller(config, robot_id=robot_id, seed=1, dt=DT)
        for tick in range(HEARD):
            ctl.step(Observation(tick, tick * DT, STILL, rays, 2.0, False, heard))
        return ctl.behaviour

    far = s_a - 3.0  # weaker than S_a: eq. 2 pulls towards it
    anchor = s_a + 0.2  # between S_a and S_d: neither force acts on it
    assert behaviour(cfg, 5, {2: anchor, 9: far}) == "stop"  # 9 follows 5: 5 stays
    assert behaviour(cfg, 9, {2: anchor, 5: far}) == "aggregation"  # 5 came before 9
    paper_rule = CFG.model_copy(update={"anchor_release_s": 0.0})
    assert behaviour(paper_rule, 5, {2: anchor, 9: far}) == "aggregation"  # eq. 2 over all
    # the option is the anchored mode's: the paper's mode keeps eq. 2 over everyone
    paper_mode = cfg.model_copy(update={"exploration": "paper"})
    assert behaviour(paper_mode, 5, {2: anchor, 9: far}) == "aggregation"


# ------------------------------------------------------------------ leaves explore


def _first_bs2_tick(
    cfg: ControllerConfig, heard: dict[int, float], ticks: int = 400
) -> tuple[int | None, int | None]:
    """Robot 3 at rest (its one lower id between S_d and S_a): (first tick anchored, BS2)."""
    ctl = Controller(cfg, robot_id=3, seed=2, dt=DT)
    rays = (2.0,) * 16
    anchored = None
    for tick in range(ticks):
        ctl.step(Observation(tick, tick * DT, STILL, rays, 2.0, False, heard))
        if anchored is None and ctl.exploration.homing is None:
            anchored = tick
        if ctl.behaviour_set == "BS2":
            return anchored, tick
        assert ctl.behaviour_set == "BS1"
    return anchored, None


def test_a_leaf_at_rest_explores_after_the_acquiescence_threshold() -> None:
    from agent.leaf import is_leaf

    s_a, s_d, _ = CFG.thresholds_dbm()
    rest = (s_a + s_d) / 2.0  # the paper's spacing: neither force wants to move it
    # a steady link keeps the thinnest margin: the robot ends any retreat and stays anchored
    assert rest >= FLOOR + CFG.anchor_margin_min_db + CFG.anchor_hysteresis_db
    # both forces from lower ids: robot 4, far, does not draw robot 3 (it is at rest)
    lower = {"anchor_disperse_from_lower": True, "anchor_aggregate_to_lower": True}
    cfg = CFG.model_copy(update=lower | {"anchor_release_s": 0.0, "anchor_leaf_explore": True})
    threshold_ticks = round(cfg.acquiescence_threshold / DT)
    # nobody above it can hold it as an anchor: blocked in all but name, it explores
    assert is_leaf(3, {1: rest, 4: FLOOR - 0.5}, FLOOR)
    anchored, bs2 = _first_bs2_tick(cfg, {1: rest, 4: FLOOR - 0.5})
    assert anchored is not None and bs2 is not None
    assert anchored + threshold_ticks <= bs2 <= anchored + threshold_ticks + 2
    # robot 4 hears it at the floor and may be anchored to it: robot 3 stays put
    assert not is_leaf(3, {1: rest, 4: FLOOR}, FLOOR)
    assert _first_bs2_tick(cfg, {1: rest, 4: FLOOR})[1] is None
    # the option off (the default) or outside the anchored mode: the paper's motivation
    off = cfg.model_copy(update={"anchor_leaf_explore": False})
    assert _first_bs2_tick(off, {1: rest})[1] is None
    paper = cfg.model_copy(update={"exploration": "paper"})
    assert _first_bs2_tick(paper, {1: rest})[1] is None


def test_only_leaves_may_start_bs2_with_the_option() -> None:
    strong = FLOOR + 15.0
    for leaves_only, followed, may in (
        (True, True, False),
        (True, False, True),
        (False, True, True),
    ):
        cfg = CFG.model_copy(update={"anchor_bs2_leaves_only": leaves_only})
        a = Anchoring(cfg, robot_id=3, dt=DT)
        heard = {1: strong, 4: FLOOR if followed else FLOOR - 0.5}  # robot 4 at the floor, or not
        feed(a, heard, ticks=HEARD)
        assert a.homing is None and a.anchors == (1,)
        assert a.leaf is not followed
        assert a.may_explore() is may, (leaves_only, followed)


def test_following_the_newest_aggregates_towards_the_highest_lower_id_at_the_floor() -> None:
    s_a, s_d, s_rw = CFG.thresholds_dbm()
    rest, near = (s_a + s_d) / 2.0, s_d + 4.0  # the paper's spacing; too close (below S_rw)
    weak = FLOOR + 0.5  # heard as a link, far below S_a
    assert near < s_rw and rest >= FLOOR + CFG.anchor_margin_min_db + CFG.anchor_hysteresis_db
    lower = {"anchor_disperse_from_lower": True, "anchor_aggregate_to_lower": True}
    base = CFG.model_copy(update=lower | {"anchor_release_s": 0.0, "c": 2, "rssi_smoothing": 1.0})

    def behaviour(follow: bool, heard: dict[int, float]) -> str:
        """Robot 5's winning behaviour once its links are established (before any BS2)."""
        ctl = Controller(base.model_copy(update={"anchor_follow_newest": follow}), 5, 2, DT)
        rays = (2.0,) * 16
        for tick in range(HEARD + 5):
            ctl.step(Observation(tick, tick * DT, STILL, rays, 2.0, False, heard))
        assert ctl.exploration.homing is None and ctl.behaviour_set == "BS1"
        return ctl.behaviour

    # robot 4, the newest, is far: drawn on towards it (the c = 2 strongest, 2 and 3, are at
    # the spacing, so S2 alone rests)
    assert behaviour(True, {2: rest, 3: rest, 4: weak}) == "aggregation"
    assert behaviour(False, {2: rest, 3: rest, 4: weak}) == "stop"
    # robot 3, the newest, is at the spacing: an older far one does not pull (S2 alone: it does)
    assert behaviour(True, {2: weak, 3: rest}) == "stop"
    assert behaviour(False, {2: weak, 3: rest}) == "aggregation"
    # robot 4 below the floor is not a link: the newest is 3, at the spacing
    assert behaviour(True, {2: rest, 3: rest, 4: FLOOR - 0.5}) == "stop"
    # dispersion is S2's: away from the c strongest lower ids, the newest among them or not
    assert behaviour(True, {1: near, 3: rest, 4: rest}) == "dispersion"
    # higher ids never count
    assert behaviour(True, {3: rest, 4: rest, 6: weak}) == "stop"


def test_following_the_newest_reads_its_link_level_not_the_rssi_of_the_readings_that_arrive() -> (
    None
):
    """A newest lower id heard on one tick in three reads 1 dB above the floor (the readings that
    arrive), but its reception share puts the link below it: it is not followed."""
    s_a, s_d, _ = CFG.thresholds_dbm()
    rest = (s_a + s_d) / 2.0
    lower = {"anchor_disperse_from_lower": True, "anchor_aggregate_to_lower": True}
    cfg = CFG.model_copy(
        update=lower
        | {"anchor_release_s": 0.0, "c": 2, "rssi_smoothing": 1.0, "anchor_follow_newest": True}
    )

    def behaviours(every: int) -> set[str]:
        """Robot 5's behaviours over the last 30 ticks, robot 4 heard on one tick in `every`."""
        ctl = Controller(cfg, 5, 2, DT)
        rays = (2.0,) * 16
        seen = set()
        for tick in range(HEARD + 60):
            heard = {2: rest, 3: rest} | ({4: FLOOR + 1.0} if tick % every == 0 else {})
            ctl.step(Observation(tick, tick * DT, STILL, rays, 2.0, False, heard))
            if tick >= HEARD + 30:
                assert ctl.exploration.homing is None and ctl.behaviour_set == "BS1"
                seen.add(ctl.behaviour)
        return seen

    assert behaviours(every=1) == {"aggregation"}  # heard on every tick: a link, followed
    assert behaviours(every=3) == {"stop"}  # mostly unheard: 3, at the spacing, is the newest


def _band(**extra: object) -> ControllerConfig:
    """The anchored mode with both forces from lower ids (the band of docs/results.md)."""
    return ControllerConfig(
        exploration="anchored",
        anchor_disperse_from_lower=True,
        anchor_aggregate_to_lower=True,
        anchor_release_s=0.0,
        c=2,
        acquiescence_threshold=2.0,  # visit BS2 too
        **extra,
    )


def _crowd(seed: int, ticks: int) -> list[Observation]:
    """Robot 4 among lower ids 0, 1, 3 and higher ids 6, 7, 9 at random levels and bearings."""
    rng = np.random.default_rng(seed)
    out = []
    free = (2.0,) * 16
    for tick in range(ticks):
        # lower ids drift across S_d and S_a (about -64 dBm), above the link floor; higher ids
        # anywhere, some close enough to push if they were counted
        swing = 7.0 * math.sin(tick / 60.0)
        heard = {n: -61.0 + swing + float(rng.normal(0, 1)) for n in (0, 1, 3)}
        heard |= {n: float(rng.uniform(-75, -50)) for n in (6, 7, 9) if rng.random() < 0.9}
        if 300 <= tick < 340:
            heard[7] = -44.0  # a follower too close: random-walk, which reads no bearing
        truth = {n: float(rng.uniform(-math.pi, math.pi)) for n in heard}
        prox = free if rng.random() < 0.9 else tuple(float(v) for v in rng.uniform(0.2, 2.0, 16))
        odo = (float(rng.uniform(0, 0.1)), 0.0, float(rng.normal(0, 0.05)))
        out.append(Observation(tick, tick * DT, odo, prox, 2.0, False, heard, truth))
    return out


def test_bearings_of_lower_ids_only_change_no_command() -> None:
    # exact oracle bearings (no draws): whatever higher ids' bearings are, no command reads them
    observations = _crowd(seed=5, ticks=800)

    def run(lower_only: bool) -> tuple[list[tuple[float, float, str]], set[int]]:
        cfg = _band(bearing="oracle", oracle_noise_deg=0.0, bearing_lower_ids_only=lower_only)
        ctl = Controller(cfg, robot_id=4, seed=1, dt=DT)
        commands, estimated = [], set()
        for o in observations:
            cmd = ctl.step(o)
            commands.append((cmd.linear, cmd.angular, ctl.behaviour))
            estimated |= set(ctl.telemetry().bearings)
        return commands, estimated

    (every, every_ids), (lower, lower_ids) = run(False), run(True)
    assert lower == every
    assert {b for _, _, b in every} >= {"dispersion", "aggregation", "random-walk"}
    assert every_ids == {0, 1, 3, 6, 7, 9} and lower_ids == {0, 1, 3}


def test_the_filter_tracks_lower_ids_only_with_the_option() -> None:
    ctl = Controller(_band(bearing="pf", bearing_lower_ids_only=True), robot_id=4, seed=1, dt=DT)
    for o in _crowd(seed=6, ticks=20):
        ctl.step(o)
    assert set(ctl.telemetry().bearings) == {0, 1, 3}


@pytest.mark.parametrize(
    "config",
    [
        {"exploration": "paper"},
        {"exploration": "anchored", "anchor_disperse_from_lower": True},
        {"exploration": "anchored", "anchor_aggregate_to_lower": True},
    ],
)
def test_lower_ids_only_needs_both_forces_from_lower_ids(config: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="bearing_lower_ids_only needs"):
        ControllerConfig(bearing_lower_ids_only=True, **config)
