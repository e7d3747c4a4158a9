"""Acquiescence, the one internal motivation (paper section 3.2, Fig. 3), which moves BS1 <-> BS2.

It measures, in seconds, how long BS1 has been trying to position the robot without getting
there. The exact rule, applied once per tick with the odometry that the previous command
produced (``Observation.odometry``, dx = forward displacement in the previous robot frame):

1. Build-up (Fig. 3a), only while BS1 runs, judged on what the previous tick's command tried:

   - ``INTERRUPTED``: a positioning behaviour (aggregation or dispersion) wanted to move but
     collision-avoidance (proximity or bumper) overrode it: ``A += dt``. This is the wall in
     the middle of the desired path: collision-avoidance keeps the robot off the wall, so its
     wheels turn freely and odometry alone would never show the failure.
   - ``DRIVE``: the positioning behaviour commanded a forward speed v >= 5 % of
     ``max_speed_mps``: ``progress = clip(dx / (v * dt), 0, 1)`` and
     ``A += dt * (1 - min(1, progress / acquiescence_progress_ok))``; a robot held in place
     gains dt per tick, one moving at >= ``acquiescence_progress_ok`` of what it asked for
     (tolerating odometry noise and acceleration limits) gains nothing.
   - ``TURN`` (positioning, but turning in place: no displacement was asked for) and
     ``NONE`` (at rest by choice, random-walk, BS0): no change.

2. Decay (Fig. 3b): while BS2 runs, ``A -= acquiescence_decay_per_s * dt``, floored at 0.
3. Reset: whenever fewer than ``acquiescence_min_neighbours`` neighbours have smoothed RSSI
   >= S_a, ``A = 0`` (so BS2 ends, or never starts, and BS1's aggregation can restore
   connectivity). This is a level, not an edge: it holds for as long as the count is low.
4. A is capped at ``acquiescence_threshold``.
5. Growing patience (beyond the paper, off by default): each time a BS2 episode ends, the
   threshold is multiplied by ``acquiescence_growth`` (at most ``MAX_GROWTH`` times the
   configured one). Exploration then dies down over time and BS1 relaxes the network into
   a settled, connected configuration instead of robots wandering off forever; with
   ``acquiescence_growth = 1`` this is exactly the paper's motivation.

Switching (Fig. 3c) is done by :mod:`agent.behaviour_sets`: BS1 -> BS2 when A reaches
``acquiescence_threshold`` (if ``bs2`` is on), BS2 -> BS1 when A is back to 0. A robot held
still by a wall therefore enters BS2 after ``threshold`` seconds and returns to BS1
``threshold / decay`` seconds later.

Parameters: ``acquiescence_threshold``, ``acquiescence_decay_per_s``,
``acquiescence_progress_ok``, ``acquiescence_min_neighbours``, ``acquiescence_growth``,
``max_speed_mps``.
"""

from __future__ import annotations

from enum import Enum

from common.scenario import ControllerConfig

MAX_GROWTH = 10.0  # patience never grows past this multiple of the configured threshold
MIN_DRIVE_FRACTION = 0.05  # below this commanded speed a tick says nothing about progress
_EPS = 1e-9  # sums of dt drift by ulps: 200 x 0.1 must reach 20.0


class Attempt(Enum):
    """What the command sent on a tick was trying to do, as far as acquiescence cares."""

    NONE = "none"
    TURN = "turn"
    DRIVE = "drive"
    INTERRUPTED = "interrupted"


# Python 3.11 finds an enum member through its class at ~0.1 us a look-up, and update() names
# them every tick: plain module names for the hot path
_NONE, _DRIVE, _INTERRUPTED = Attempt.NONE, Attempt.DRIVE, Attempt.INTERRUPTED


class Acquiescence:
    """The motivation's value and the attempt awaiting its odometry verdict."""

    def __init__(self, config: ControllerConfig, dt: float) -> None:
        self._threshold = config.acquiescence_threshold
        self._max_threshold = MAX_GROWTH * config.acquiescence_threshold
        self._growth = config.acquiescence_growth
        self._decay = config.acquiescence_decay_per_s
        self._progress_ok = config.acquiescence_progress_ok
        self._min_neighbours = config.acquiescence_min_neighbours
        self._min_speed = MIN_DRIVE_FRACTION * config.max_speed_mps
        self._dt = dt
        self.value = 0.0
        self._attempt = Attempt.NONE
        self._commanded = 0.0
        self._aborted = False

    @property
    def threshold(self) -> float:
        return self._threshold

    def record(self, attempt: Attempt, commanded_linear: float) -> None:
        """Remember what this tick's command tries; judged when the next odometry arrives."""
        self._attempt = attempt
        self._commanded = commanded_linear

    def update(self, forward_dx: float, strong_neighbours: int, bs2_running: bool) -> float:
        """Apply build-up or decay, then the reset rule; return the new value."""
        dt = self._dt
        if bs2_running:
            self.value = max(0.0, self.value - self._decay * dt)
        elif self._attempt is _INTERRUPTED:
            self.value += dt
        elif self._attempt is _DRIVE and self._commanded >= self._min_speed:
            progress = min(max(forward_dx / (self._commanded * dt), 0.0), 1.0)
            self.value += dt * (1.0 - min(1.0, progress / self._progress_ok))
        if strong_neighbours < self._min_neighbours:
            self.value = 0.0
        if self.value >= self._threshold - _EPS:
            self.value = self._threshold
        elif self.value <= _EPS:
            self.value = 0.0
            if bs2_running and not self._aborted:  # this BS2 episode is over
                self._threshold = min(self._threshold * self._growth, self._max_threshold)
        self._aborted = False
        self._attempt = _NONE
        self._commanded = 0.0
        return self.value

    def abort(self) -> None:
        """End the running BS2 episode now (the tether, agent/tether.py).

        Patience does not grow: the episode was cut short, not spent, and the robot should
        try again (elsewhere, the wall-follower picks its side at random) as soon as the paper
        would.
        """
        self.value = 0.0
        self._aborted = True

    def reached(self) -> bool:
        return self.value >= self._threshold

    def exhausted(self) -> bool:
        return self.value <= 0.0
