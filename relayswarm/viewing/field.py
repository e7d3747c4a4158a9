"""``--record-field``: the RSSI heat map as a Foxglove ``Grid`` on ``/field``.

Each cell holds the best mean RSSI (dBm, float32 ``rssi_dbm``) a client standing at its centre
would read from any live node, through the world's own channel: path loss, walls and the
static shadowing field, no temporal part (``worldserver.metrics.signal_map``, what
``result.json``'s signal coverage counts), coloured with ``red``/``green``/``blue``/``alpha``
on the same scale as the links (transparent where nothing is heard above sensitivity and
outside the building). One grid every ``FIELD_EVERY_S`` simulated seconds (and the last
state), because each costs a whole grid of channel evaluations.

The world does not publish the field: the observer rebuilds the channel from the run's own
scenario and map (the field is a function of them) and places the nodes where the state says.
So it needs the scenario: ``run`` has it, ``view`` (which knows only what the world publishes)
does not offer it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from foxglove.channels import GridChannel
from foxglove.messages import (
    Grid,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    Quaternion,
    Vector2,
    Vector3,
)

from common.messages import WorldState
from relayswarm.viewing.channels import FRAME, RSSI_STRONG_DBM, RSSI_WEAK_DBM, _stamp, ns

FIELD_EVERY_S = 30.0
_CELL = np.dtype(
    [("rssi_dbm", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
)


def _rgba(dbm: np.ndarray, heard: np.ndarray) -> np.ndarray:
    """The links' red-yellow-green scale, per cell; alpha 0 where nothing is heard."""
    u = np.clip((dbm - RSSI_WEAK_DBM) / (RSSI_STRONG_DBM - RSSI_WEAK_DBM), 0.0, 1.0)
    u = np.where(np.isfinite(u), u, 0.0)
    r = np.where(u < 0.5, 0.9, 0.9 - 1.6 * (u - 0.5))
    g = np.where(u < 0.5, 0.15 + 1.4 * u, 0.85 - 0.3 * (u - 0.5))
    out = np.stack([r, g, np.full_like(u, 0.1), np.where(heard, 0.55, 0.0)], axis=-1)
    return np.round(out * 255).astype(np.uint8)


class FieldRecorder:
    def __init__(self, scenario: Any, world_map: Any, context: Any) -> None:
        from worldserver.world import World

        self.world = World(scenario, world_map)
        self.boundary = world_map.boundary
        self.channel = GridChannel("/field", context=context)
        self._next_t = -math.inf

    def __call__(self, state: WorldState) -> None:
        if state.t < self._next_t and not state.finished:
            return
        self._next_t = state.t + FIELD_EVERY_S - 1e-9
        from worldserver import metrics

        snap = self.world.snapshot()
        for r in state.robots:
            if 0 < r.id < len(snap["positions"]):
                snap["positions"][r.id] = [r.x, r.y]
                snap["alive"][r.id] = r.alive
        self.world.restore(snap)
        sm = metrics.signal_map(self.world, self.boundary)
        best = sm.best_dbm
        heard = np.isfinite(best) & (best >= sm.sensitivity_dbm)
        cells = np.zeros(best.shape, dtype=_CELL)
        cells["rssi_dbm"] = np.where(np.isfinite(best), best, np.nan)
        rgba = _rgba(best, heard)
        for k, name in enumerate(("red", "green", "blue", "alpha")):
            cells[name] = rgba[..., k]
        step = float(sm.x[1] - sm.x[0]) if len(sm.x) > 1 else 1.0
        fields = [
            PackedElementField(
                name="rssi_dbm", offset=0, type=PackedElementFieldNumericType.Float32
            )
        ] + [
            PackedElementField(name=n, offset=4 + k, type=PackedElementFieldNumericType.Uint8)
            for k, n in enumerate(("red", "green", "blue", "alpha"))
        ]
        grid = Grid(
            timestamp=_stamp(state.t),
            frame_id=FRAME,
            pose=Pose(
                position=Vector3(x=float(sm.x[0]) - step / 2, y=float(sm.y[0]) - step / 2, z=-0.01),
                orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            column_count=len(sm.x),
            cell_size=Vector2(x=step, y=step),
            row_stride=len(sm.x) * _CELL.itemsize,
            cell_stride=_CELL.itemsize,
            fields=fields,
            data=cells.tobytes(),
        )
        self.channel.log(grid, log_time=ns(state.t))
