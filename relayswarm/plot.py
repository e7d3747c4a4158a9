"""final.png: map, coverage discs, links, robots coloured by behaviour set (paper Fig. 4/6).

With a signal map (issue 12) the background is a heat map of the best connected router's mean
RSSI at each grid cell (the world's own channel, walls and static field included) with the
sensitivity contour: the part of the floor a client would actually hear the network in.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from worldserver.maps import MapModel

if TYPE_CHECKING:
    from worldserver.metrics import SignalMap

SET_COLOURS = {"BS0": "tab:red", "BS1": "tab:blue", "BS2": "tab:orange", "dead": "black"}


def plot_final(
    path: Path,
    world_map: MapModel,
    positions: np.ndarray,
    alive: np.ndarray,
    links: np.ndarray,
    range_m: float,
    behaviour_sets: Mapping[int, str],
    title: str,
    signal: SignalMap | None = None,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle
    from matplotlib.patches import Polygon as MplPolygon

    xmin, ymin, xmax, ymax = _extent(world_map, positions, range_m)
    width = 11.0
    height = max(3.5, min(11.0, width * (ymax - ymin) / max(xmax - xmin, 1e-6) + 1.0))
    fig, ax = plt.subplots(figsize=(width, height), dpi=110)
    outline = None
    if world_map.boundary is not None:
        coords = np.asarray(world_map.boundary.exterior.coords)
        outline = MplPolygon(coords, fill=False, lw=1.5, ec="black")
        ax.add_patch(outline)
    if signal is not None:
        draw_signal(ax, signal)
    for i in np.flatnonzero(alive if signal is None else []):  # clipped to the building
        disc = Circle(positions[i], range_m, color="tab:green", alpha=0.06, lw=0)
        ax.add_patch(disc)
        if outline is not None:
            disc.set_clip_path(outline)
    for solid in world_map.solids:
        colour = "dimgray" if solid.kind == "wall" else "saddlebrown"
        ax.add_patch(
            MplPolygon(np.asarray(solid.footprint.exterior.coords), fc=colour, ec=colour, lw=0.5)
        )
    _draw_robots(ax, positions, alive, links, behaviour_sets)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _draw_robots(
    ax: Any,
    positions: np.ndarray,
    alive: np.ndarray,
    links: np.ndarray,
    behaviour_sets: Mapping[int, str],
) -> None:
    """Links, the ground station and each router coloured by its behaviour set."""
    ii, jj = np.nonzero(np.triu(links, 1))
    for i, j in zip(ii, jj, strict=True):
        ax.plot(*positions[[i, j]].T, color="tab:purple", lw=0.7, alpha=0.6)
    ax.plot(*positions[0], marker="s", ms=10, color="black", label="ground station", ls="none")
    for name, colour in SET_COLOURS.items():
        ids = [
            i
            for i in range(1, len(positions))
            if behaviour_sets.get(i, "BS1" if alive[i] else "dead") == name
        ]
        if ids:
            ax.plot(
                *positions[ids].T,
                "o",
                ms=6,
                color=colour,
                ls="none",
                label=name,
                mec="white",
                mew=0.5,
            )


def draw_signal(ax, signal: SignalMap, label: str = "best connected router") -> None:
    """Heat map of ``signal.best_connected_dbm`` and its sensitivity contour, on ``ax``."""
    lo, hi = signal.sensitivity_dbm - 15.0, signal.sensitivity_dbm + 40.0
    img = np.clip(signal.best_connected_dbm, lo, hi)  # -inf (out of reach) -> lo, NaN stays
    dx = signal.x[1] - signal.x[0] if len(signal.x) > 1 else 1.0
    dy = signal.y[1] - signal.y[0] if len(signal.y) > 1 else 1.0
    extent = (
        signal.x[0] - dx / 2,
        signal.x[-1] + dx / 2,
        signal.y[0] - dy / 2,
        signal.y[-1] + dy / 2,
    )
    mesh = ax.imshow(
        img, origin="lower", extent=extent, cmap="viridis", vmin=lo, vmax=hi, alpha=0.8, zorder=0
    )
    ax.figure.colorbar(mesh, ax=ax, fraction=0.025, pad=0.01, label=f"{label}, mean dBm")
    filled = np.where(np.isfinite(signal.best_connected_dbm), signal.best_connected_dbm, lo - 50)
    if filled.shape[0] > 1 and filled.shape[1] > 1:
        ax.contour(
            signal.x,
            signal.y,
            np.where(signal.inside, filled, lo - 50),
            levels=[signal.sensitivity_dbm],
            colors="white",
            linewidths=1.0,
            linestyles="solid",
        )


def _extent(
    world_map: MapModel, positions: np.ndarray, range_m: float
) -> tuple[float, float, float, float]:
    if world_map.boundary is not None:
        xmin, ymin, xmax, ymax = world_map.boundary.bounds
        pad = 0.03 * max(xmax - xmin, ymax - ymin)
        return xmin - pad, ymin - pad, xmax + pad, ymax + pad
    lo = positions.min(axis=0) - range_m
    hi = positions.max(axis=0) + range_m
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
