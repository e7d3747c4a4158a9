"""``relayswarm replay``: a recording as an animation (GIF with pillow, MP4 with ffmpeg).

Reads the recording's ``/world/map`` and ``/world/state`` channels (JSON, see
:mod:`relayswarm.viewing.channels`) with the ``mcap`` reader and draws, with matplotlib, the
walls, the links coloured by RSSI, the robots coloured by behaviour set (a red ring: cut off
from the base) and the time and coverage in a corner. Frame k shows the latest state at
simulated time ``from + k * speed / fps``; there are ``floor((to - from) * fps / speed) + 1``
frames.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from relayswarm.viewing.channels import RSSI_STRONG_DBM, RSSI_WEAK_DBM, SET_COLOURS, rssi_rgb


class ReplayError(ValueError):
    """A recording or option replay cannot use: one line, exit status 2."""


def read_recording(path: Path) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The map (or None) and every state, in time order, from a recording."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    if not path.is_file():
        raise ReplayError(f"{path}: no such recording")
    world_map: dict[str, Any] | None = None
    states: list[dict[str, Any]] = []
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            for _, channel, message in reader.iter_messages(topics=["/world/map", "/world/state"]):
                data = json.loads(message.data)
                if channel.topic == "/world/map":
                    world_map = world_map or data
                else:
                    states.append(data)
    except (McapError, json.JSONDecodeError, UnicodeDecodeError, OSError, ValueError) as err:
        raise ReplayError(f"{path}: not a readable relayswarm recording: {err}") from None
    if not states:
        raise ReplayError(f"{path}: the recording has no /world/state messages")
    states.sort(key=lambda s: s["t"])
    return world_map, states


def frame_times(t0: float, t1: float, speed: float, fps: int) -> np.ndarray:
    n = math.floor((t1 - t0) * fps / speed + 1e-9) + 1
    return t0 + np.arange(n) * (speed / fps)


def _writer(out: Path, fps: int) -> Any:
    from matplotlib import animation

    suffix = out.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise ReplayError(
                f"--out {out}: an mp4 needs ffmpeg, which is not installed here "
                "(install ffmpeg, or write a .gif)"
            )
        return animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    raise ReplayError(f"--out {out}: the animation must be a .gif or an .mp4")


def _patch(rings: list[list[list[float]]], **kw: Any) -> Any:
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    verts, codes = [], []
    for ring in rings:
        verts += [tuple(p) for p in ring]
        codes += [MplPath.MOVETO] + [MplPath.LINETO] * (len(ring) - 2) + [MplPath.CLOSEPOLY]
    return PathPatch(MplPath(verts, codes), **kw)


def _frames(
    states: list[dict[str, Any]], speed: float, t_from: float | None, t_to: float | None, fps: int
) -> tuple[np.ndarray, np.ndarray]:
    """The frames' simulated times and, for each, the recorded state it shows."""
    first, last = states[0]["t"], states[-1]["t"]
    t0 = first if t_from is None else t_from
    t1 = last if t_to is None else t_to
    if t0 > last or t1 < first:
        raise ReplayError(f"the recording covers t={first:g}..{last:g} s, not {t0:g}..{t1:g}")
    if t1 < t0:
        raise ReplayError(f"--from {t0:g} is after --to {t1:g}")
    times = frame_times(t0, t1, speed, fps)
    state_t = np.array([s["t"] for s in states])
    index = np.clip(np.searchsorted(state_t, times + 1e-9, side="right") - 1, 0, len(states) - 1)
    return times, index


def _figure(
    plt: Any, world_map: dict[str, Any] | None, states: list[dict[str, Any]], width_in: float
) -> tuple[Any, Any, tuple[float, float] | None]:
    """The figure and axes sized to the map (or the robots' extent), the map and the legend
    drawn; the base."""
    xs = [r["x"] for s in states for r in s["robots"]]
    ys = [r["y"] for s in states for r in s["robots"]]
    if world_map is not None and world_map.get("boundary"):
        bx, by = zip(*world_map["boundary"], strict=True)
        xs, ys = list(bx), list(by)
    xmin, xmax, ymin, ymax = min(xs), max(xs), min(ys), max(ys)
    pad = 0.04 * max(xmax - xmin, ymax - ymin, 1.0)
    xmin, xmax, ymin, ymax = xmin - pad, xmax + pad, ymin - pad, ymax + pad
    band = 0.45  # inches above the map for the time, coverage and the legend
    height = min(max(width_in * (ymax - ymin) / (xmax - xmin), 1.5), 12.0) + band
    fig = plt.figure(figsize=(width_in, height), dpi=100)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0 - band / height))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_axis_off()
    base = None
    if world_map is not None:
        if world_map.get("boundary"):
            ax.add_patch(_patch([world_map["boundary"]], fill=False, lw=1.2, ec="black"))
        for solid in world_map["solids"]:
            colour = "dimgray" if solid["kind"] == "wall" else "saddlebrown"
            ax.add_patch(_patch(solid["rings"], fc=colour, ec=colour, lw=0.3))
        ax.add_patch(_patch([world_map["spawn"]], fill=False, ec="tab:green", lw=0.8, ls="--"))
        base = tuple(world_map["base"])
        ax.plot(*base, marker="s", ms=7, color="black", ls="none")
    handles = [
        ax.plot([], [], "o", color=colour, label=name, ls="none", ms=5)[0]
        for name, colour in SET_COLOURS.items()
    ]
    fig.legend(handles=handles, loc="upper right", fontsize=8, ncol=4, frameon=False)
    return fig, ax, base


def render(
    recording: Path,
    out: Path,
    speed: float = 100.0,
    t_from: float | None = None,
    t_to: float | None = None,
    fps: int = 10,
    width_in: float = 8.0,
) -> int:
    """Write the animation; the number of frames."""
    writer = _writer(out, fps)
    world_map, states = read_recording(recording)
    times, index = _frames(states, speed, t_from, t_to, fps)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation
    from matplotlib.collections import LineCollection

    fig, ax, base = _figure(plt, world_map, states, width_in)
    links = LineCollection([], linewidths=1.0, alpha=0.9, zorder=2)
    ax.add_collection(links)
    cut = ax.scatter([], [], s=110, facecolors="none", edgecolors="red", linewidths=1.2, zorder=3)
    robots = ax.scatter([], [], s=28, zorder=4, edgecolors="white", linewidths=0.4)
    label = fig.text(0.01, 0.99, "", va="top", ha="left", fontsize=9, family="monospace")

    def draw(k: int) -> Any:
        s = states[index[k]]
        pos = {r["id"]: (r["x"], r["y"]) for r in s["robots"]}
        if base is not None:
            pos[0] = base
        segs, cols = [], []
        for i, j, dbm in s["links"]:
            if i in pos and j in pos:
                segs.append([pos[i], pos[j]])
                cols.append(rssi_rgb(dbm))
        links.set_segments(segs)
        links.set_color(cols)
        xy = np.array([[r["x"], r["y"]] for r in s["robots"]]).reshape(-1, 2)
        robots.set_offsets(xy)
        robots.set_facecolors([SET_COLOURS[r["behaviour_set"]] for r in s["robots"]])
        off = [[r["x"], r["y"]] for r in s["robots"] if r["alive"] and not r["connected"]]
        cut.set_offsets(np.array(off).reshape(-1, 2))
        label.set_text(
            f"t = {times[k]:6.1f} s  coverage {s['coverage_m2']:5.0f} m²\n"
            f"connected {100 * s['connected_fraction']:3.0f} %  links {len(s['links'])}"
        )
        return links, robots, cut, label

    anim = animation.FuncAnimation(fig, draw, frames=len(times), blit=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        anim.save(str(out), writer=writer, dpi=100)
    finally:
        plt.close(fig)
    return len(times)


__all__ = ["RSSI_STRONG_DBM", "RSSI_WEAK_DBM", "ReplayError", "frame_times", "read_recording"]
