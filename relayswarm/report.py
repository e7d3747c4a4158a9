"""What every run leaves behind: result.json (DESIGN section 4), final.png and a summary table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from worldserver.episode import Episode


def finish(episode: Episode, out_dir: Path, extra: dict[str, Any]) -> dict[str, Any]:
    """Write result.json and final.png for a finished episode; return the result."""
    from relayswarm.plot import plot_final

    out_dir.mkdir(parents=True, exist_ok=True)
    result = episode.result() | extra
    write_result(out_dir, result)
    w = episode.world
    sets = {r["id"]: r["behaviour_set"] for r in result["robots_final"]}
    title = (
        f"{result['scenario']} / {result['map']}: {result['robots']} robots, c={result['c']}, "
        f"BS2 {'on' if result['bs2'] else 'off'}, t={result['sim_time_s']:.0f} s, "
        f"coverage {result['coverage_m2']:.0f} m²"
        + (
            f", signal coverage {100 * result['connected_signal_coverage_fraction']:.0f} % "
            f"(radio {result['radio']['preset']})"
            if result.get("connected_signal_coverage_fraction") is not None
            else ""
        )
    )
    plot_final(
        out_dir / "final.png",
        episode.map,
        w.positions,
        w.alive,
        w.link_matrix(),
        episode.scenario.radio.mean_range_m,
        sets,
        title,
        episode.signal,
    )
    return result


def write_result(out_dir: Path, result: dict[str, Any]) -> None:
    tmp = out_dir / "result.json.tmp"
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(out_dir / "result.json")


def _share(fraction: float | None) -> str:
    return "-" if fraction is None else f"{100 * fraction:.1f} %"


def summary_table(result: dict[str, Any], out_dir: Path) -> Table:
    t = Table(title=f"relayswarm run: {out_dir}", show_header=True, header_style="bold")
    t.add_column("metric")
    t.add_column("value", justify="right")
    frac = result.get("coverage_fraction")
    rows = [
        ("scenario / map", f"{result['scenario']} / {result['map']}"),
        (
            "robots, c, BS2, bearing",
            f"{result['robots']}, {result['c']}, {result['bs2']}, {result['bearing']}",
        ),
        ("transport / mode", f"{result['transport']} / {result['mode']}"),
        (
            "simulated time",
            f"{result['sim_time_s']:.1f} s ({result['ticks']} ticks, settled: {result['settled']})",
        ),
        ("wall time", f"{result['wall_time_s']:.1f} s (+{result['startup_s']:.1f} s start-up)"),
        (
            "coverage",
            f"{result['coverage_m2']:,.0f} m²"
            + (f" ({100 * frac:.1f} %)" if frac is not None else ""),
        ),
        ("initial coverage", f"{result['initial_coverage_m2']:,.0f} m²"),
        ("connected coverage", f"{result['connected_coverage_m2']:,.0f} m²"),
        (
            "signal coverage (all / connected)",
            _share(result.get("signal_coverage_fraction"))
            + " / "
            + _share(result.get("connected_signal_coverage_fraction")),
        ),
        ("connected to base", f"{100 * result['connected_to_base_fraction']:.0f} %"),
        ("degree min / mean", f"{result['min_degree']} / {result['mean_degree']:.2f}"),
        ("biconnected", str(result["biconnected"])),
        (
            "connected time",
            f"{100 * result.get('connected_time_fraction', 0.0):.1f} % "
            f"({result.get('disconnected_router_seconds', 0.0):,.0f} router-s cut off; "
            f"articulation routers {result.get('articulation_routers', [])})",
        ),
        ("deploy time (95 %)", f"{result['deploy_time_s']:.0f} s"),
        ("distance travelled", f"{result['distance_travelled_m']:,.0f} m"),
        ("failures", str(len(result["failures"]))),
        ("rejected messages", str(result["rejected_messages"])),
    ]
    for k, v in rows:
        t.add_row(k, v)
    return t


def print_summary(result: dict[str, Any], out_dir: Path) -> None:
    console = Console()
    console.print(summary_table(result, out_dir))
    console.print(f"wrote {out_dir / 'result.json'} and {out_dir / 'final.png'}")


def status_line(t: float, coverage_m2: float, connected_fraction: float) -> str:
    """The one-line progress figure both transports show."""
    connected = 100 * connected_fraction
    return f"t={t:7.0f} s  coverage {coverage_m2:9,.0f} m²  connected {connected:3.0f} %"
