"""Who the neighbours are: per-neighbour RSSI smoothing and the paper's "c closest" selection.

Smoothing: each neighbour's RSSI goes through an exponential moving average
``S <- S + rssi_smoothing * (rssi - S)`` (the first reading initialises it), because S_a and
S_d are only ~0.56 dB apart while a single reading carries ~2 dB of shadowing noise. A
neighbour not heard for more than ``neighbour_timeout_ticks`` ticks is forgotten, so a dead or
departed robot stops pulling; when it is heard again it starts afresh.

Selection ("closest" = strongest smoothed RSSI; ties broken by the lower id so that runs are
reproducible), ``closest_rule`` picks one of the two readings of "the c closest neighbours that
comply with the condition" (DESIGN section 7):

- ``closest-then-filter`` (default): take the c strongest neighbours, then keep those that
  satisfy the behaviour's condition. A far neighbour outside the c strongest never pulls, so
  links can stretch past S_a; this is the reading that reproduces the paper's coverage.
- ``filter-then-closest`` (literal): of the neighbours that satisfy the condition, the c
  strongest.

Attention (``bearing_max_neighbours`` = K, off by default): in a crowd the robot attends to
its K strongest neighbours only (:func:`attended`): only they get a bearing estimate and enter
the force sums, so the agent's work per tick stops growing with the crowd. With
``closest-then-filter`` and K >= c this changes nothing the force sums use (they take the c
strongest anyway; random-walk's "too close" looks at the strongest); acquiescence and the
tether still count every neighbour heard.

Reads: ``Observation.tick``, ``Observation.rssi``. Parameters: ``rssi_smoothing``,
``neighbour_timeout_ticks``, ``c``, ``closest_rule``, ``bearing_max_neighbours``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from itertools import repeat
from operator import itemgetter
from typing import Literal

from agent.behaviours import Neighbour

ClosestRule = Literal["closest-then-filter", "filter-then-closest"]
_tuple_new = tuple.__new__
_rssi = itemgetter(1)  # Neighbour.rssi, as a C key function


class NeighbourTable:
    """Smoothed RSSI per neighbour id, with forgetting of neighbours that went quiet."""

    def __init__(self, smoothing: float, timeout_ticks: int) -> None:
        if not 0.0 < smoothing <= 1.0:
            raise ValueError(f"rssi smoothing must be in (0, 1], got {smoothing}")
        self._alpha = smoothing
        self._timeout = timeout_ticks
        self._smoothed: dict[int, float] = {}
        self._last_heard: dict[int, int] = {}

    def update(self, tick: int, rssi: Mapping[int, float]) -> dict[int, float]:
        """Fold in one tick of readings; return the smoothed RSSI of every current neighbour."""
        smoothed, last_heard, alpha = self._smoothed, self._last_heard, self._alpha
        for nid, value in rssi.items():
            previous = smoothed.get(nid)
            smoothed[nid] = value if previous is None else previous + alpha * (value - previous)
            last_heard[nid] = tick
        # everyone was heard this tick (the usual case): nobody can have timed out, skip the scan
        if len(last_heard) > len(rssi):
            for nid in [n for n, last in last_heard.items() if tick - last > self._timeout]:
                del smoothed[nid]
                del last_heard[nid]
        return dict(smoothed)

    @property
    def smoothed(self) -> dict[int, float]:
        return dict(self._smoothed)

    def __len__(self) -> int:
        return len(self._smoothed)


def attended(smoothed: Mapping[int, float], k: int | None) -> Mapping[int, float]:
    """The k strongest of ``smoothed`` (ties: lower id), in its order; all of it if k is None."""
    if k is None or len(smoothed) <= k:
        return smoothed
    # ids in order, then a stable sort by RSSI alone, as in ranked(): the order of sorting
    # (-rssi, id) tuples (ties: lower id), with float comparisons instead of tuple ones
    keep = set(sorted(sorted(smoothed), key=smoothed.__getitem__, reverse=True)[:k])
    return {n: s for n, s in smoothed.items() if n in keep}


class Ranked(list[Neighbour]):
    """Neighbours already in :func:`strongest` order: strongest first, ties by the lower id.

    The controller ranks its neighbours once a tick (:func:`ranked`); the force behaviours'
    selections of such a list are slices instead of a sort each, and BS1's random-walk trigger
    (any neighbour above S_rw) reads its first (ids are unique, so the order is total and any
    correct sort gives this one).
    """


def ranked(smoothed: Mapping[int, float], bearings: Mapping[int, float]) -> Ranked:
    """``smoothed``'s neighbours with their bearings (0 when none yet), strongest first."""
    # Built in id order, then sorted by RSSI alone, descending: the sort is stable (reverse=True
    # keeps equal keys in their order), so ties stay lower id first, the order of sorting
    # (-rssi, id) tuples, but the comparisons are of floats, not of tuples (a quarter faster).
    # map() over tuple.__new__ builds each named tuple in C, without the Python-level __new__
    # a NamedTuple call goes through; it is the same object.
    ids = sorted(smoothed)
    out = Ranked(
        map(
            _tuple_new,
            repeat(Neighbour),
            zip(
                ids,
                map(smoothed.__getitem__, ids),
                map(bearings.get, ids, repeat(0.0)),
                strict=True,
            ),
        )
    )
    out.sort(key=_rssi, reverse=True)
    return out


def strongest(neighbours: Iterable[Neighbour], c: int) -> list[Neighbour]:
    """The c neighbours with the strongest RSSI, strongest first (ties: lower id first)."""
    if isinstance(neighbours, Ranked):
        return neighbours[:c]
    return sorted(neighbours, key=lambda n: (-n.rssi, n.id))[:c]


def select(
    neighbours: Sequence[Neighbour],
    c: int,
    rule: ClosestRule,
    condition: Callable[[float], bool],
) -> list[Neighbour]:
    """The neighbours a force behaviour sums over, under the chosen reading of the paper."""
    if rule == "closest-then-filter":
        return [n for n in strongest(neighbours, c) if condition(n.rssi)]
    if rule == "filter-then-closest":
        kept = [n for n in neighbours if condition(n.rssi)]
        return strongest(Ranked(kept) if isinstance(neighbours, Ranked) else kept, c)
    raise ValueError(f"unknown closest_rule {rule!r}")
