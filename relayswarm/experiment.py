"""`relayswarm experiment paper`: the paper's simulations (section 4) beside its numbers.

Conditions: obstacle-free space with c = 2, 3, 4, 5 (paper Fig. 4 and the min-connections
figures) and the office with BS1 only and with BS2 (Fig. 6). Each runs for K seeds, J at a
time, in-process by default (the same agent code; lockstep makes it equal to zenoh) or as
real `relayswarm run` processes with ``--transport zenoh``. Bearings are the paper's assumption
(``oracle``: known, plus noise); ``office BS2 pf`` repeats the office with the particle filter.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

PAPER_INITIAL_OPEN_M2 = 31_416.0


@dataclass(frozen=True)
class Condition:
    name: str
    scenario: str
    overrides: dict[str, Any]
    paper: dict[str, tuple[float, float | None]] = field(
        default_factory=dict
    )  # metric -> (mean, std)


def _open(c: int, coverage: float, min_deg: tuple[float, float]) -> Condition:
    return Condition(
        f"open c={c}",
        "open",
        {"controller.c": c, "controller.bearing": "oracle"},
        {"coverage_m2": (coverage, None), "min_degree": min_deg},
    )


PAPER_C2 = 204_846.75
CONDITIONS = (
    _open(2, PAPER_C2, (1.8, 0.41)),
    _open(3, PAPER_C2, (2.18, 0.82)),  # "quite similar" to c = 2
    _open(4, PAPER_C2 * (1 - 0.058), (2.68, 0.55)),
    _open(5, PAPER_C2 * (1 - 0.19), (2.98, 0.77)),
    Condition(
        "office BS1",
        "office",
        {"controller.bs2": False, "controller.bearing": "oracle"},
        {"coverage_m2": (1294.0, 103.0), "coverage_fraction": (0.4313, 0.0343)},
    ),
    Condition(
        "office BS2",
        "office",
        {"controller.bs2": True, "controller.bearing": "oracle"},
        {"coverage_m2": (2932.0, 63.0), "coverage_fraction": (0.9773, 0.021)},
    ),
    # ablation: the same with bearings estimated by the particle filter (the `run` default)
    Condition(
        "office BS2 pf",
        "office",
        {"controller.bs2": True, "controller.bearing": "pf"},
        {"coverage_m2": (2932.0, 63.0), "coverage_fraction": (0.9773, 0.021)},
    ),
)

METRICS = (
    "coverage_m2",
    "coverage_ratio",
    "coverage_fraction",
    "min_degree",
    "mean_degree",
    "connected_to_base_fraction",
    "deploy_time_s",
    "sim_time_s",
    "distance_travelled_m",
)


def _slug(name: str) -> str:
    return name.replace(" ", "_").replace("=", "")


def run_one(
    cond: Condition, seed: int, max_time: float | None, transport: str, out: Path
) -> dict[str, Any]:
    """One run of one condition; writes its result.json and final.png under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    over = dict(cond.overrides) | {"seed": seed}
    if max_time is not None:
        over["max_time_s"] = max_time
    if transport == "zenoh":
        args = [
            sys.executable,
            "-m",
            "relayswarm",
            "run",
            "--scenario",
            cond.scenario,
            "--seed",
            str(seed),
            "--out",
            str(out),
        ]
        if "controller.c" in over:
            args += ["--c", str(over["controller.c"])]
        if "controller.bearing" in over:
            args += ["--bearing", str(over["controller.bearing"])]
        if "controller.bs2" in over:
            args.append("--bs2" if over["controller.bs2"] else "--no-bs2")
        if max_time is not None:
            args += ["--max-time", str(max_time)]
        subprocess.run(args, check=True, capture_output=True, timeout=3600)
        return json.loads((out / "result.json").read_text())
    from common import scenario as scen
    from relayswarm.inproc import build_episode, run_inproc
    from relayswarm.report import finish
    from worldserver.maps import load_map

    sc = scen.load(cond.scenario).with_overrides(**over)
    episode = build_episode(sc, load_map(sc.map), [])
    wall = run_inproc(episode)
    return finish(
        episode,
        out,
        {"transport": "inproc", "startup_s": 0.0, "wall_time_s": round(wall, 3), "processes": []},
    )


def _job(args: tuple[Condition, int, float | None, str, Path]) -> tuple[str, int, dict[str, Any]]:
    cond, seed, max_time, transport, out = args
    return cond.name, seed, run_one(cond, seed, max_time, transport, out)


def _row(result: dict[str, Any]) -> dict[str, Any]:
    row = {k: result.get(k) for k in METRICS}
    row["coverage_ratio"] = result["coverage_m2"] / result["initial_coverage_m2"]
    row["biconnected"] = result["biconnected"]
    row["all_connected"] = result["connected_to_base_fraction"] >= 1.0 - 1e-9
    row["series"] = result["coverage_series"]
    return row


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"runs": len(rows)}
    for k in METRICS:
        vals = np.array([r[k] for r in rows if r.get(k) is not None], dtype=float)
        if len(vals):
            out[k] = {
                "mean": float(vals.mean()),
                "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0,
            }
    out["fraction_all_connected"] = float(np.mean([r["all_connected"] for r in rows]))
    out["fraction_biconnected"] = float(np.mean([r["biconnected"] for r in rows]))
    return out


def run_experiment(
    runs: int,
    jobs: int,
    transport: str,
    out: Path,
    max_time: float | None,
    conditions: tuple[Condition, ...] = CONDITIONS,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    tasks = [
        (c, seed, max_time, transport, out / "runs" / _slug(c.name) / f"s{seed}")
        for c in conditions
        for seed in range(1, runs + 1)
    ]
    results: dict[str, list[dict[str, Any]]] = {c.name: [] for c in conditions}
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_job, t) for t in tasks]
        for fut in as_completed(futures):
            name, seed, result = fut.result()
            row = _row(result) | {"seed": seed}
            results[name].append(row)
            if progress:
                progress(
                    f"{name} seed {seed}: coverage {result['coverage_m2']:,.0f} m², "
                    f"connected {100 * result['connected_to_base_fraction']:.0f} %"
                )
    for rows in results.values():
        rows.sort(key=lambda r: r["seed"])
    summary = {c.name: summarise(results[c.name]) for c in conditions}
    doc = {
        "runs_per_condition": runs,
        "transport": transport,
        "max_time_s": max_time,
        "conditions": {
            c.name: {
                "scenario": c.scenario,
                "overrides": c.overrides,
                "paper": c.paper,
                "summary": summary[c.name],
                "runs": results[c.name],
            }
            for c in conditions
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(doc, indent=1) + "\n")
    (out / "results.md").write_text(results_markdown(doc))
    figures(doc, out)
    return doc


def _fmt(mean: float, std: float | None, digits: int) -> str:
    return f"{mean:,.{digits}f}" + ("" if std is None else f" ± {std:,.{digits}f}")


def results_markdown(doc: dict[str, Any]) -> str:
    lines = [
        f"Runs per condition: {doc['runs_per_condition']}; transport {doc['transport']}"
        + (f"; max time {doc['max_time_s']} s" if doc["max_time_s"] else ""),
        "",
        "| condition | metric | relayswarm (mean ± std) | paper | ratio |",
        "|---|---|---|---|---|",
    ]
    for name, cond in doc["conditions"].items():
        s = cond["summary"]
        for metric, (pm, ps) in cond["paper"].items():
            ours = s.get(metric)
            if ours is None:
                continue
            digits = 0 if metric == "coverage_m2" else 3
            ratio = ours["mean"] / pm if pm else math.nan
            lines.append(
                f"| {name} | {metric} | {_fmt(ours['mean'], ours['std'], digits)} | "
                f"{_fmt(pm, ps, digits)} | {ratio:.2f} |"
            )
        extra = [("coverage_ratio", 2), ("connected_to_base_fraction", 3), ("deploy_time_s", 0)]
        for metric, digits in extra:
            if metric in s:
                lines.append(
                    f"| {name} | {metric} | "
                    f"{_fmt(s[metric]['mean'], s[metric]['std'], digits)} | | |"
                )
        lines.append(
            f"| {name} | runs fully connected / biconnected | "
            f"{s['fraction_all_connected']:.0%} / {s['fraction_biconnected']:.0%} | | |"
        )
    return "\n".join(lines) + "\n"


def figures(doc: dict[str, Any], out: Path) -> None:
    """coverage over time per condition, min connections per c; final configurations are per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), dpi=110)
    for name, cond in doc["conditions"].items():
        ax = axes[0] if name.startswith("open") else axes[1]
        series = [np.array(r["series"]) for r in cond["runs"]]
        n = min(len(s) for s in series)
        t = series[0][:n, 0]
        cov = np.mean([s[:n, 1] for s in series], axis=0)
        ax.plot(t, cov, label=name)
    for ax, title in zip(axes, ("obstacle-free", "office"), strict=True):
        ax.set_xlabel("simulated time (s)")
        ax.set_ylabel("coverage (m², mean over seeds)")
        ax.set_title(f"coverage over time, {title}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "coverage_over_time.png")
    plt.close(fig)

    opens = [(n, c) for n, c in doc["conditions"].items() if n.startswith("open")]
    if opens:
        fig, ax = plt.subplots(figsize=(5.5, 4), dpi=110)
        cs = [int(n.split("=")[1]) for n, _ in opens]
        ours = [c["summary"]["min_degree"] for _, c in opens]
        paper = [c["paper"]["min_degree"] for _, c in opens]
        ax.errorbar(
            np.array(cs) - 0.05,
            [o["mean"] for o in ours],
            [o["std"] for o in ours],
            fmt="o-",
            capsize=3,
            label="relayswarm",
        )
        ax.errorbar(
            np.array(cs) + 0.05,
            [p[0] for p in paper],
            [p[1] for p in paper],
            fmt="s--",
            capsize=3,
            label="paper",
        )
        ax.set_xlabel("c")
        ax.set_ylabel("minimum connections per robot")
        ax.set_xticks(cs)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "min_connections.png")
        plt.close(fig)
