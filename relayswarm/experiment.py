"""`relayswarm experiment SUITE`: named sets of conditions, K seeds each, one runner.

Suites (:data:`SUITES`):

- ``paper``: the paper's simulations (section 4) beside its numbers. Obstacle-free space with
  c = 2, 3, 4, 5 (paper Fig. 4 and the min-connections figures) and the office with BS1 only
  and with BS2 (Fig. 6). Bearings are the paper's assumption (``oracle``: known, plus noise);
  ``office BS2 pf`` repeats the office with the particle filter.
- ``ablations`` (issue 3): (a) the two readings of "the c closest neighbours that comply" in
  open space, c = 2..5; (b) pf vs oracle bearings, with the filter's bearing error; (c) radio
  shadowing and wall attenuation; (d) the random-walk and acquiescence thresholds. (b)-(d) in
  the office with BS2 and its default (pf) settings.
- ``buildings``: 20 robots with BS2 on the other shipped floor plans, office settings.
- ``beyond``: the office and the buildings, the paper's exploration vs ``tether``.
- ``radio`` (issue 12) and ``connectivity`` (issue 13): see their conditions below.
- ``tuning``: the connectivity suite's modes on generated floors 1-20, the floors a rule may be
  tuned on; ``connectivity`` judges it on floors 101-120, which tuning never looks at.

Each condition runs for K seeds, J at a time, in-process by default (the same agent code;
lockstep makes it equal to zenoh) or as real `relayswarm run` processes with
``--transport zenoh``. A condition belongs to the tables named by its ``groups`` (one table per
ablation); the paper suite has none and keeps its single table against the paper.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from relayswarm.options import RunOptions, override_keys

PAPER_INITIAL_OPEN_M2 = 31_416.0


@dataclass(frozen=True)
class Condition:
    name: str
    scenario: str
    overrides: dict[str, Any]
    paper: dict[str, tuple[float, float | None]] = field(
        default_factory=dict
    )  # metric -> (mean, std)
    groups: tuple[str, ...] = ()  # the tables (ablations) this condition is a row of
    bearing_error: bool = False  # sample the bearing estimates against the truth (inproc only)
    radio: str | None = None  # a --radio preset for this condition (None: the scenario's)
    seeds: tuple[int, ...] | None = None  # these seeds (the first K with --runs K), not 1..K
    generated: bool = False  # the map is `maps generate --seed SEED` (style by seed), per run
    fail: tuple[str, ...] = ()  # --fail specs; "central@mid": the most central at max time / 2


PAPER_C2 = 204_846.75
PAPER_OPEN = {  # c -> (coverage m², min connections mean, std); c = 3 "quite similar" to c = 2
    2: (PAPER_C2, 1.8, 0.41),
    3: (PAPER_C2, 2.18, 0.82),
    4: (PAPER_C2 * (1 - 0.058), 2.68, 0.55),
    5: (PAPER_C2 * (1 - 0.19), 2.98, 0.77),
}


def _open(c: int, suffix: str = "", **overrides: Any) -> Condition:
    """Open space with the paper's figures for this c; extra keyword overrides name a variant."""
    coverage, mean, std = PAPER_OPEN[c]
    return Condition(
        f"open c={c}{suffix}",
        "open",
        {"controller.c": c, "controller.bearing": "oracle"}
        | {k.replace("__", "."): v for k, v in overrides.items()},
        {"coverage_m2": (coverage, None), "min_degree": (mean, std)},
    )


CONDITIONS = (
    _open(2),
    _open(3),
    _open(4),
    _open(5),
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

PAPER_OFFICE_BS2 = {"coverage_m2": (2932.0, 63.0), "coverage_fraction": (0.9773, 0.021)}

RULE = "closest rule (open space, oracle bearings)"
BEARINGS = "bearings: pf vs oracle"
RADIO = "radio: shadowing and walls (office, BS2, pf)"
THRESHOLDS = "thresholds (office, BS2, pf)"
OFFICE_DEFAULT = Condition(  # the `run` default: rows of (b), (c) and (d)
    "office BS2 pf (default)",
    "office",
    {},
    PAPER_OFFICE_BS2,
    groups=(BEARINGS, RADIO, THRESHOLDS),
    bearing_error=True,
)


def _office(name: str, group: str, **overrides: Any) -> Condition:
    """A variant of the default office run (keyword ``controller__c`` means ``controller.c``)."""
    return Condition(
        f"office {name}",
        "office",
        {k.replace("__", "."): v for k, v in overrides.items()},
        PAPER_OFFICE_BS2,
        groups=(group,),
    )


def _rule(c: int, rule: str) -> Condition:
    """Ablation (a); its c = 2 closest-then-filter run is also (b)'s open-space oracle row."""
    cond = _open(c, f" {rule}", controller__closest_rule=rule)
    oracle_row = (c, rule) == (2, "closest-then-filter")
    return Condition(
        cond.name,
        cond.scenario,
        cond.overrides,
        cond.paper,
        groups=(RULE, BEARINGS) if oracle_row else (RULE,),
        bearing_error=oracle_row,
    )


ABLATIONS = (
    *(
        _rule(c, rule)
        for rule in ("closest-then-filter", "filter-then-closest")
        for c in (2, 3, 4, 5)
    ),
    Condition(
        "open c=2 pf",
        "open",
        {"controller.c": 2, "controller.bearing": "pf"},
        groups=(BEARINGS,),
        bearing_error=True,
    ),
    OFFICE_DEFAULT,
    Condition(
        "office BS2 oracle",
        "office",
        {"controller.bearing": "oracle"},
        PAPER_OFFICE_BS2,
        groups=(BEARINGS,),
        bearing_error=True,
    ),
    *(
        _office(f"shadowing {sigma:g} dB", RADIO, radio__shadowing_sigma_db=sigma)
        for sigma in (0.0, 4.0, 8.0)
    ),
    _office("walls 0 dB", RADIO, radio__wall_attenuation_db=0.0),
    _office("random walk 1.6 m", THRESHOLDS, controller__random_walk_m=1.6),
    _office("random walk 3.2 m", THRESHOLDS, controller__random_walk_m=3.2),
    _office("acquiescence threshold 10 s", THRESHOLDS, controller__acquiescence_threshold=10.0),
    _office("acquiescence threshold 40 s", THRESHOLDS, controller__acquiescence_threshold=40.0),
    _office("acquiescence decay 0.125 /s", THRESHOLDS, controller__acquiescence_decay_per_s=0.125),
    _office("acquiescence decay 0.5 /s", THRESHOLDS, controller__acquiescence_decay_per_s=0.5),
)

BUILDING_MAPS = ("corridor", "twocorridor", "lshape")
BUILDINGS_GROUP = "other buildings (20 robots, BS2, pf, office settings)"
BUILDINGS = tuple(Condition(m, m, {}, groups=(BUILDINGS_GROUP,)) for m in BUILDING_MAPS)

TETHER = {"controller.exploration": "tether"}
BEYOND = tuple(
    Condition(f"{m} {label}", m, over, PAPER_OFFICE_BS2 if m == "office" else {}, groups=(m,))
    for m in ("office", *BUILDING_MAPS)
    for label, over in (("paper", {}), ("tether", TETHER))
)

RADIO_GROUP = "radio: the office in the kind and measured-office channels (oracle bearings)"
RADIO_SUITE = tuple(
    Condition(
        f"office {bs} {preset}",
        "office",
        {"controller.bs2": bs == "BS2", "controller.bearing": "oracle"},
        groups=(RADIO_GROUP,),
        radio=preset,
    )
    for preset in ("kind", "measured-office")
    for bs in ("BS1", "BS2")
)
ANCHORED = {"controller.exploration": "anchored"}
CONNECTIVITY_MODES = (("paper", {}), ("tether", TETHER), ("anchored", ANCHORED))
CONNECTIVITY_PREFIX = "connectivity: "
RADIO_PRESETS = ("kind", "measured-office")
GENERATED_EVAL_SEEDS = tuple(range(101, 121))  # never looked at while tuning
GENERATED_TUNING_SEEDS = tuple(range(1, 21))  # the floors a rule may be tuned on
FAIL_AT = "central@mid"
RECONNECT_WITHIN_S = 300.0


def _generated(name: str, over: dict[str, Any], group: str, seeds: tuple[int, ...]) -> Condition:
    """One run on each generated floor `maps generate --seed SEED` (style by seed)."""
    return Condition(name, "office", over, groups=(group,), seeds=seeds, generated=True)


def _connectivity() -> tuple[Condition, ...]:
    """Issue 13: the paper's exploration, the tether and anchoring, where connectivity breaks."""
    out = []
    for radio in RADIO_PRESETS:
        for label, over in CONNECTIVITY_MODES:
            g_office = f"{CONNECTIVITY_PREFIX}office, {radio} channel"
            g_build = f"{CONNECTIVITY_PREFIX}corridor, twocorridor, lshape, {radio} channel"
            out.append(
                Condition(
                    f"office {label} {radio}",
                    "office",
                    over,
                    groups=(g_office,),
                    seeds=tuple(range(1, 11)),
                    radio=radio,
                )
            )
            out += [
                Condition(
                    f"{m} {label} {radio}", m, over, groups=(g_build,), seeds=(1, 2, 3), radio=radio
                )
                for m in BUILDING_MAPS
            ]
    for label, over in CONNECTIVITY_MODES:
        out.append(
            _generated(
                f"generated {label} kind",
                over,
                f"{CONNECTIVITY_PREFIX}generated floors 101-120 (one run each), kind",
                GENERATED_EVAL_SEEDS,
            )
        )
        out.append(
            Condition(
                f"office {label} central killed",
                "office",
                over,
                groups=(f"{CONNECTIVITY_PREFIX}office, the most central router killed mid-run",),
                seeds=tuple(range(1, 11)),
                fail=(FAIL_AT,),
            )
        )
    return tuple(out)


CONNECTIVITY = _connectivity()
TUNING = tuple(
    _generated(
        f"tuning {label} kind",
        over,
        "tuning: generated floors 1-20 (one run each), kind",
        GENERATED_TUNING_SEEDS,
    )
    for label, over in CONNECTIVITY_MODES
)

SUITES: dict[str, tuple[Condition, ...]] = {
    "paper": CONDITIONS,
    "ablations": ABLATIONS,
    "buildings": BUILDINGS,
    "beyond": BEYOND,
    "radio": RADIO_SUITE,
    "connectivity": CONNECTIVITY,
    "tuning": TUNING,
}


def select(conditions: Iterable[Condition], only: Iterable[str] = ()) -> tuple[Condition, ...]:
    """The conditions whose name contains one of ``only`` (all of them when it is empty)."""
    wanted = tuple(only)
    conds = tuple(conditions)
    picked = tuple(c for c in conds if not wanted or any(w in c.name for w in wanted))
    if not picked:
        raise ValueError(
            f"--only {', '.join(wanted)}: no condition matches; there are "
            + ", ".join(repr(c.name) for c in conds)
        )
    return picked


def check_scenarios(conditions: Iterable[Condition]) -> None:
    """Each condition's scenario with its own overrides, so a bad --set fails before any run.

    Per condition, not once on the office: a key valid only in one mode (anchored) is judged
    on the rows that run it, and the error names the row where it would not be.
    """
    from common import scenario as scen

    for cond in conditions:
        try:
            scen.load(scenario_ref(cond.scenario)).with_overrides(**cond.overrides)
        except ValueError as err:
            raise ValueError(f"{cond.name}: {err}") from None


def with_overrides(
    conditions: Iterable[Condition], extra: Mapping[str, Any]
) -> tuple[Condition, ...]:
    """Every condition with ``extra`` scenario keys set too (`experiment --pf-kernel numba`).

    They enter each run's key, so --resume never mixes runs made with and without them.
    """
    return tuple(dataclasses.replace(c, overrides={**c.overrides, **extra}) for c in conditions)


def in_channel(conditions: Iterable[Condition], radio: str) -> tuple[Condition, ...]:
    """Every condition run in the ``radio`` preset (`experiment --radio`), named for it.

    The channel a name or table title ends with ("generated anchored kind", "office, kind
    channel") becomes ``radio``, or ``radio`` is added, so a table never names a channel its runs
    were not in. Conditions that then coincide (a suite's own kind and measured-office rows of
    one mode) are run once.
    """
    out: dict[str, Condition] = {}
    for c in conditions:
        moved = dataclasses.replace(
            c,
            name=channel_label(c.name, radio, f" {radio}"),
            groups=tuple(channel_label(g, radio, f", {radio}") for g in c.groups),
            radio=radio,
        )
        twin = out.setdefault(moved.name, moved)
        if twin != moved:  # one name for two different things would drop one of them
            raise ValueError(f"--radio {radio}: two different conditions named {moved.name!r}")
    return tuple(out.values())


def channel_label(text: str, radio: str, suffix: str = "") -> str:
    """``text`` with the last channel it names (a `--radio` preset) made ``radio``, else
    ``suffix`` added (`--only` filters: nothing)."""
    from common.scenario import radio_presets

    names = "|".join(map(re.escape, radio_presets()))
    found = list(re.finditer(rf"\b(?:{names})\b", text))
    if not found:
        return text + suffix
    return text[: found[-1].start()] + radio + text[found[-1].end() :]


def scenario_ref(name: str) -> str:
    """A built-in scenario name, or the path of a scenario file shipped in relayswarm/scenarios."""
    from common.scenario import BUILTIN_SCENARIOS

    if name in BUILTIN_SCENARIOS or name.endswith(".toml"):
        return name
    shipped = Path(__file__).parent / "scenarios" / f"{name}.toml"
    return str(shipped) if shipped.is_file() else name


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


OPTIONAL_METRICS = (  # only in the rows of the conditions that measure them
    "bearing_error_median_deg",
    "bearing_error_p90_deg",
    "connected_coverage_m2",  # grouped suites: the area the base can actually reach
    "connected_coverage_fraction",
    "signal_coverage_fraction",  # issue 12: through the world's own channel, on a grid
    "connected_time_fraction",  # the connectivity suite's (issue 13)
    "disconnected_router_seconds",
    "articulation_routers_n",
    "entry_room_fraction",
    "reconnected_after_s",
    "connected_signal_coverage_fraction",
)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "", name.replace(" ", "_").replace("=", ""))


def scenario_toml(data: dict[str, Any]) -> str:
    """A scenario's model_dump as TOML, for child runs.

    TOML has no null: a None is left out, so the field takes its default (which is None).
    """

    def drop_none(table: dict[str, Any]) -> dict[str, Any]:
        return {
            k: drop_none(v) if isinstance(v, dict) else v for k, v in table.items() if v is not None
        }

    return tomli_w.dumps(drop_none(data))


def _radio(cond: Condition, radio: str | None) -> str | None:
    """The preset a run of ``cond`` uses: the experiment's --radio, else the condition's."""
    return radio if radio is not None else cond.radio


def run_options(
    cond: Condition, seed: int, max_time: float | None, radio: str | None = None
) -> tuple[RunOptions, dict[str, Any]]:
    """One run of ``cond`` as `run` options, and the scenario overrides no option carries."""
    over = dict(cond.overrides)
    given = {name: over.pop(key) for name, key in override_keys().items() if key in over}
    opts = RunOptions(
        scenario=scenario_ref(cond.scenario),
        seed=seed,
        max_time=max_time,
        radio=_radio(cond, radio),
        fail=cond.fail,
        **given,
    )
    return opts, over


def _zenoh_args(
    cond: Condition, seed: int, max_time: float | None, out: Path, radio: str | None = None
) -> list[str]:
    """`relayswarm run` arguments: the options as flags, any other override in a file."""
    opts, over = run_options(cond, seed, max_time, radio)
    if over:  # the file carries the preset too, so `run --radio` finds it there and keeps it
        from relayswarm.runconfig import scenario_of

        sc = scenario_of(RunOptions(scenario=opts.scenario, radio=opts.radio), over)
        path = out / "scenario.toml"
        path.write_text(scenario_toml(sc.model_dump()))
        opts = dataclasses.replace(opts, scenario=str(path))
    return [sys.executable, "-m", "relayswarm", "run", *opts.as_args(), "--out", str(out)]


def run_one(
    cond: Condition,
    seed: int,
    max_time: float | None,
    transport: str,
    out: Path,
    radio: str | None = None,
) -> dict[str, Any]:
    """One run of one condition; writes its result.json and final.png under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    cond = _concrete(cond, seed, max_time, out)
    if transport == "zenoh":
        args = _zenoh_args(cond, seed, max_time, out, radio)
        subprocess.run(args, check=True, capture_output=True, timeout=3600)
        return _with_extras(out, json.loads((out / "result.json").read_text()), cond)
    from relayswarm.inproc import BearingErrorSampler, build_episode, run_inproc
    from relayswarm.report import finish
    from relayswarm.runconfig import resolve

    episode = build_episode(*resolve(*run_options(cond, seed, max_time, radio)))
    sampler = BearingErrorSampler() if cond.bearing_error else None
    wall = run_inproc(episode, observer=sampler)
    extra = {
        "transport": "inproc",
        "startup_s": 0.0,
        "wall_time_s": round(wall, 3),
        "processes": [],
    }
    result = finish(episode, out, extra | (sampler.summary() if sampler else {}))
    return _with_extras(out, result, cond)


def _with_extras(out: Path, result: dict[str, Any], cond: Condition) -> dict[str, Any]:
    """Add the connectivity suite's per-run figures to result.json (so --resume finds them)."""
    extras = _connectivity_extras(result, cond.overrides.get("map", ""))
    if extras:
        result = result | extras
        (out / "result.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _concrete(cond: Condition, seed: int, max_time: float | None, out: Path) -> Condition:
    """Resolve what a condition leaves to the run: its generated floor, `central@mid`."""
    over = dict(cond.overrides)
    if cond.generated:
        from worldserver import mapgen

        floor = out / "floor.geojson"
        floor.write_text(mapgen.generate_text(seed, mapgen.STYLES[seed % len(mapgen.STYLES)]))
        over["map"] = str(floor)
    fail = list(cond.fail)
    if any(f.endswith("@mid") for f in fail):
        from common import scenario as scen

        full = max_time or scen.load(scenario_ref(cond.scenario)).max_time_s
        mid = full / 2.0
        fail = [f.replace("@mid", f"@{mid:g}") for f in fail]
        # never settle before the failure has had its chance to be repaired
        over["min_time_s"] = min(full, mid + 2 * RECONNECT_WITHIN_S)
    return dataclasses.replace(cond, overrides=over, fail=tuple(fail))


def _connectivity_extras(result: dict[str, Any], map_ref: str) -> dict[str, Any]:
    """Per-run figures the connectivity tables need beyond result.json's own keys."""
    extra: dict[str, Any] = {}
    if result.get("failures"):
        extra["reconnected_after_s"] = result["failures"][0].get("reconnected_after_s")
    path = Path(map_ref)
    if path.suffix == ".geojson" and path.is_file():
        room = json.loads(path.read_text()).get("entry_room")
        if room:
            x0, y0, x1, y1 = room
            alive = [r for r in result["robots_final"] if r["alive"]]
            inside = sum(1 for r in alive if x0 <= r["x"] <= x1 and y0 <= r["y"] <= y1)
            extra["entry_room_fraction"] = inside / max(1, len(alive))
    return extra


def _job(
    args: tuple[Condition, int, float | None, str, Path, str | None],
) -> tuple[str, int, dict[str, Any]]:
    cond, seed, max_time, transport, out, radio = args
    return cond.name, seed, run_one(cond, seed, max_time, transport, out, radio)


def _row(result: dict[str, Any], grouped: bool = False) -> dict[str, Any]:
    """The metrics of one run kept in results.json (grouped suites add connected coverage)."""
    row = {k: result.get(k) for k in METRICS}
    row["coverage_ratio"] = result["coverage_m2"] / result["initial_coverage_m2"]
    row["biconnected"] = result["biconnected"]
    row["all_connected"] = result["connected_to_base_fraction"] >= 1.0 - 1e-9
    row |= {k: result[k] for k in OPTIONAL_METRICS if k in result}
    if "articulation_routers" in result:
        row["articulation_routers_n"] = len(result["articulation_routers"])
    if result.get("failures"):
        row["reconnected_after_s"] = result["failures"][0].get("reconnected_after_s")
        row["reconnected"] = row["reconnected_after_s"] is not None and (
            row["reconnected_after_s"] <= RECONNECT_WITHIN_S
        )
    if grouped:
        row["connected_coverage_m2"] = result["connected_coverage_m2"]
        fraction = result["coverage_fraction"]
        row["connected_coverage_fraction"] = (
            result["connected_coverage_m2"] / (result["coverage_m2"] / fraction)
            if fraction
            else None
        )
    row["series"] = result["coverage_series"]
    return row


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and std (over seeds) of every metric the runs carry, and the connected shares."""
    out: dict[str, Any] = {"runs": len(rows)}
    for k in (*METRICS, *OPTIONAL_METRICS):
        vals = np.array([r[k] for r in rows if r.get(k) is not None], dtype=float)
        if len(vals):
            out[k] = {
                "mean": float(vals.mean()),
                "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0,
            }
    out["fraction_all_connected"] = float(np.mean([r["all_connected"] for r in rows]))
    out["fraction_biconnected"] = float(np.mean([r["biconnected"] for r in rows]))
    if any("reconnected" in r for r in rows):
        out["fraction_reconnected"] = float(np.mean([r.get("reconnected", False) for r in rows]))
    if any("entry_room_fraction" in r for r in rows):
        out["entry_room_max"] = max(r.get("entry_room_fraction", 0.0) for r in rows)
    return out


def _run_key(cond: Condition, max_time: float | None, radio: str | None = None) -> dict[str, Any]:
    """What makes a finished run reusable by --resume: the same condition, time limit, radio."""
    key = {
        "scenario": cond.scenario,
        "overrides": cond.overrides,
        "bearing_error": cond.bearing_error,
        "max_time_s": max_time,
    }
    if _radio(cond, radio) is not None:  # absent for the scenario's own channel, as before
        key["radio"] = _radio(cond, radio)
    return key


def _finished(run_dir: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The result of a run already in ``run_dir`` for this key, if there is one."""
    try:
        if json.loads((run_dir / "condition.json").read_text()) != key:
            return None
        return json.loads((run_dir / "result.json").read_text())
    except (OSError, ValueError):
        return None


def _seeds(cond: Condition, runs: int) -> tuple[int, ...]:
    """The seeds a condition runs: 1..runs, or the first ``runs`` of its own."""
    return tuple(range(1, runs + 1)) if cond.seeds is None else cond.seeds[:runs]


def planned_runs(conditions: Iterable[Condition], runs: int) -> int:
    """How many runs ``--runs runs`` asks of these conditions (some have fewer seeds)."""
    return sum(len(_seeds(c, runs)) for c in conditions)


def run_experiment(
    runs: int,
    jobs: int,
    transport: str,
    out: Path,
    max_time: float | None,
    conditions: tuple[Condition, ...] = CONDITIONS,
    progress: Callable[[str], None] | None = None,
    resume: bool = False,
    tabulate: tuple[Condition, ...] = (),
    radio: str | None = None,
) -> dict[str, Any]:
    """Run every condition for seeds 1..runs; write results.json, results.md and the figures.

    Runs go seed-major (every condition's seed 1 first), so an interrupted experiment has the
    most conditions covered. With ``resume``, runs already finished in ``out`` for the same
    condition and time limit are reused, and the conditions of ``tabulate`` enter the tables
    with whatever finished runs of theirs ``out`` holds (a suite built up in several calls).
    A run that fails is reported through ``progress`` and the others go on; the tables are
    written from the runs that finished and then the failures are raised. ``radio`` (a
    `--radio` preset) puts every condition in that channel.
    """
    run_dir = {c.name: out / "runs" / _slug(c.name) for c in (*conditions, *tabulate)}
    results: dict[str, list[dict[str, Any]]] = {c.name: [] for c in conditions}
    if resume:  # every finished run of the suite's conditions in `out`, whatever its seed
        for c in {c.name: c for c in (*tabulate, *conditions)}.values():
            found = [_finished(d, _run_key(c, max_time, radio)) for d in run_dir[c.name].glob("s*")]
            rows = [_row(r, bool(c.groups)) | {"seed": r["seed"]} for r in found if r]
            if rows or c.name in results:
                results[c.name] = rows
    tasks = []
    for k in range(max(len(_seeds(c, runs)) for c in conditions)):
        for c in conditions:
            if k >= len(_seeds(c, runs)):
                continue
            seed = _seeds(c, runs)[k]
            if any(r["seed"] == seed for r in results[c.name]):
                if progress:
                    progress(f"{c.name} seed {seed}: reused the finished run in {out}")
            else:
                tasks.append((c, seed, max_time, transport, run_dir[c.name] / f"s{seed}", radio))
    by_name = {c.name: c for c in (*conditions, *tabulate)}
    order = dict.fromkeys(c.name for c in (*tabulate, *conditions))  # the suite's order
    conditions = tuple(by_name[n] for n in order if n in results)
    failed = _run_tasks(tasks, jobs, results, progress)
    for rows in results.values():
        rows.sort(key=lambda r: r["seed"])
    doc = _document(runs, transport, max_time, radio, conditions, results, failed)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(doc, indent=1) + "\n")
    if doc["conditions"]:
        (out / "results.md").write_text(results_markdown(doc))
        figures(doc, out)
    if failed:
        raise RuntimeError(f"{len(failed)} run(s) failed: " + "; ".join(failed))
    return doc


def _run_tasks(
    tasks: list[tuple[Condition, int, float | None, str, Path, str | None]],
    jobs: int,
    results: dict[str, list[dict[str, Any]]],
    progress: Callable[[str], None] | None,
) -> list[str]:
    """Run the tasks ``jobs`` at a time, adding each one's row to ``results``; the failures."""
    failed: list[str] = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(_job, t): t for t in tasks}
        for fut in as_completed(futures):
            cond, seed, max_time, _, run_dir, radio = futures[fut]
            try:
                name, seed, result = fut.result()
            except Exception as err:  # one broken run must not lose the hours spent on the rest
                failed.append(f"{cond.name} seed {seed}: {type(err).__name__}: {err}")
                if progress:
                    progress(f"FAILED {failed[-1]}")
                continue
            (run_dir / "condition.json").write_text(
                json.dumps(_run_key(cond, max_time, radio)) + "\n"
            )
            results[name].append(_row(result, bool(cond.groups)) | {"seed": seed})
            if progress:
                progress(
                    f"{name} seed {seed}: coverage {result['coverage_m2']:,.0f} m², "
                    f"connected {100 * result['connected_to_base_fraction']:.0f} % "
                    f"(sim {result['sim_time_s']:,.0f} s, wall {result['wall_time_s']:.0f} s)"
                )
    return failed


def _document(
    runs: int,
    transport: str,
    max_time: float | None,
    radio: str | None,
    conditions: tuple[Condition, ...],
    results: dict[str, list[dict[str, Any]]],
    failed: list[str],
) -> dict[str, Any]:
    """results.json: the settings, and per condition with runs its summary and its rows."""
    done = tuple(c for c in conditions if results[c.name])
    doc: dict[str, Any] = {
        "runs_per_condition": runs,
        "transport": transport,
        "max_time_s": max_time,
        **({"radio": radio} if radio is not None else {}),
        "conditions": {
            c.name: {
                "scenario": c.scenario,
                "overrides": c.overrides,
                "paper": c.paper,
                "summary": summarise(results[c.name]),
                "runs": results[c.name],
            }
            | ({"groups": list(c.groups)} if c.groups else {})
            for c in done
        },
    }
    if failed:
        doc["failed_runs"] = failed
    return doc


def _fmt(mean: float, std: float | None, digits: int) -> str:
    return f"{mean:,.{digits}f}" + ("" if std is None else f" ± {std:,.{digits}f}")


def _groups(doc: dict[str, Any]) -> dict[str, list[str]]:
    """Table title -> condition names, in the order they first appear."""
    out: dict[str, list[str]] = {}
    for name, cond in doc["conditions"].items():
        for g in cond.get("groups", ()):
            out.setdefault(g, []).append(name)
    return out


def results_markdown(doc: dict[str, Any]) -> str:
    """The paper suite: one table against the paper. Grouped suites: one table per group."""
    counts = sorted({c["summary"]["runs"] for c in doc["conditions"].values()})
    runs = f"{counts[0]}-{counts[-1]}" if len(counts) > 1 else counts[0]
    lines = [
        f"Runs per condition: {runs}; transport {doc['transport']}"
        + (f"; max time {doc['max_time_s']} s" if doc["max_time_s"] else "")
        + (f"; radio {doc['radio']}" if doc.get("radio") else ""),
        "",
    ]
    groups = _groups(doc)
    if not groups:
        lines += _paper_table(doc["conditions"])
    for title, names in groups.items():
        table = _connectivity_table if title.startswith(CONNECTIVITY_PREFIX) else _group_table
        lines += [f"### {title}", "", *table({n: doc["conditions"][n] for n in names}), ""]
    for failure in doc.get("failed_runs", ()):
        lines.append(f"FAILED: {failure}")
    return "\n".join(lines).rstrip("\n") + "\n"


def _paper_table(conditions: dict[str, Any]) -> list[str]:
    lines = [
        "| condition | metric | relayswarm (mean ± std) | paper | ratio |",
        "|---|---|---|---|---|",
    ]
    for name, cond in conditions.items():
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
    return lines


def _group_head(vs_paper: bool, signal: bool, bearings: bool) -> list[str]:
    return [
        "condition",
        "runs",
        "coverage m²",
        "coverage",
        *(["vs paper"] if vs_paper else []),
        "connected coverage",
        *(["signal coverage", "connected signal coverage"] if signal else []),
        "connected fraction",
        "all connected",
        "biconnected",
        "min degree",
        "deploy time (s)",
        *(["bearing error median / p90 (°)"] if bearings else []),
    ]


def _group_table(conditions: dict[str, Any]) -> list[str]:
    """One ablation: a row per condition, the paper's figure beside ours where it has one."""
    summaries = [c["summary"] for c in conditions.values()]
    bearings = any("bearing_error_median_deg" in s for s in summaries)
    signal = any("signal_coverage_fraction" in s for s in summaries)
    vs_paper = any("coverage_m2" in c["paper"] for c in conditions.values())
    head = _group_head(vs_paper, signal, bearings)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, cond in conditions.items():
        s, paper, n = cond["summary"], cond["paper"], cond["summary"]["runs"]

        def ms(metric: str, digits: int, scale: float = 1.0, s: dict[str, Any] = s) -> str:
            if metric not in s:
                return "-"
            return _fmt(scale * s[metric]["mean"], scale * s[metric]["std"], digits)

        if "coverage_fraction" in s:
            cov = f"{ms('coverage_fraction', 1, 100.0)} %"
            connected = f"{ms('connected_coverage_fraction', 1, 100.0)} %"
        else:
            cov = f"{ms('coverage_ratio', 2)} x initial"
            connected = f"{ms('connected_coverage_m2', 0)} m²"
        min_deg = ms("min_degree", 2)
        if "min_degree" in paper:
            min_deg += f" (paper {paper['min_degree'][0]:.2f})"
        row = [name, str(n), ms("coverage_m2", 0), cov]
        if vs_paper:
            pm = paper.get("coverage_m2")
            row.append(f"{s['coverage_m2']['mean'] / pm[0]:.2f}" if pm else "-")
        row.append(connected)
        if signal:
            row += [
                f"{ms('signal_coverage_fraction', 1, 100.0)} %",
                f"{ms('connected_signal_coverage_fraction', 1, 100.0)} %",
            ]
        row += [
            ms("connected_to_base_fraction", 3),
            f"{round(s['fraction_all_connected'] * n)}/{n}",
            f"{round(s['fraction_biconnected'] * n)}/{n}",
            min_deg,
            ms("deploy_time_s", 0),
        ]
        if bearings:
            med, p90 = s.get("bearing_error_median_deg"), s.get("bearing_error_p90_deg")
            row.append(f"{med['mean']:.1f} / {p90['mean']:.1f}" if med and p90 else "-")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _connectivity_table(conditions: dict[str, Any]) -> list[str]:
    """Issue 13's figures: how often and how long the network is whole, and what it covers."""
    head = [
        "condition",
        "runs",
        "coverage",
        "connected coverage",
        "connected signal coverage",
        "all connected",
        "connected time",
        "router-s cut off",
        "biconnected",
        "articulation routers",
        "in entry room (max)",
        f"reconnected <= {RECONNECT_WITHIN_S:.0f} s",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, cond in conditions.items():
        s, n = cond["summary"], cond["summary"]["runs"]

        def ms(metric: str, digits: int, scale: float = 1.0, s: dict[str, Any] = s) -> str:
            if metric not in s:
                return "-"
            return _fmt(scale * s[metric]["mean"], scale * s[metric]["std"], digits)

        lines.append(
            "| "
            + " | ".join(
                [
                    name,
                    str(n),
                    f"{ms('coverage_fraction', 1, 100.0)} %",
                    f"{ms('connected_coverage_fraction', 1, 100.0)} %",
                    f"{ms('connected_signal_coverage_fraction', 1, 100.0)} %",
                    f"{round(s['fraction_all_connected'] * n)}/{n}",
                    ms("connected_time_fraction", 3),
                    ms("disconnected_router_seconds", 0),
                    f"{round(s['fraction_biconnected'] * n)}/{n}",
                    ms("articulation_routers_n", 1),
                    f"{100 * s['entry_room_max']:.0f} %" if "entry_room_max" in s else "-",
                    f"{round(s['fraction_reconnected'] * n)}/{n}"
                    if "fraction_reconnected" in s
                    else "-",
                ]
            )
            + " |"
        )
    return lines


def _mean_series(
    cond: dict[str, Any], pad: bool, fraction: bool, column: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds of a coverage_series column (1: coverage, 2: connected fraction) against
    time: truncated to the shortest run, or each run held at its last value (a settled run
    keeps its state); coverage in m², or with ``fraction`` as a share of the floor."""
    series = [np.array(r["series"]) for r in cond["runs"]]
    if fraction:
        series = [
            s * [1.0, 1.0 / (r["coverage_m2"] / r["coverage_fraction"]), 1.0]
            for s, r in zip(series, cond["runs"], strict=True)
        ]
    n = max(len(s) for s in series) if pad else min(len(s) for s in series)
    longest = max(series, key=len)
    col = [
        np.concatenate([s[:n, column], np.full(max(0, n - len(s)), s[-1, column])]) for s in series
    ]
    return longest[:n, 0], np.mean(col, axis=0)


def _has_floor(cond: dict[str, Any]) -> bool:
    """Every run has a floor area (a map boundary), so coverage can be shown as a share of it."""
    return all(r.get("coverage_fraction") for r in cond["runs"])


SMOOTH_S = 100  # samples (one per simulated second) in the connected-fraction running mean


def figures(doc: dict[str, Any], out: Path) -> None:
    """Coverage (and, for grouped suites, connected fraction) over time, one panel per table;
    min connections / coverage per c. Final configurations are per run
    (runs/CONDITION/sSEED/final.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = doc["conditions"]
    groups = _groups(doc)
    panels = _panels(conds, groups)
    for column, filename in ((1, "coverage_over_time.png"), (2, "connected_over_time.png")):
        if column == 2 and not groups:
            break
        fig = _over_time(plt, conds, panels, bool(groups), column)
        fig.savefig(out / filename)
        plt.close(fig)
    if not groups:
        opens = [n for n in conds if n.startswith("open")]
        if opens:
            fig, ax = plt.subplots(figsize=(5.5, 4), dpi=110)
            _plot_vs_c(ax, {"relayswarm": opens}, conds, "min_degree", "o-")
            ax.set_ylabel("minimum connections per robot")
            ax.legend()
            fig.tight_layout()
            fig.savefig(out / "min_connections.png")
            plt.close(fig)
        return
    for title, names in groups.items():
        if not all("controller.c" in conds[n]["overrides"] for n in names) or len(names) < 2:
            continue
        fig = _c_trend(plt, conds, title, names)
        fig.savefig(out / f"c_trend_{_slug(title.split(' (')[0])}.png")
        plt.close(fig)


def _panels(conds: dict[str, Any], groups: dict[str, list[str]]) -> dict[str, list[str]]:
    """Panel title -> its conditions: one per table, split where it mixes floors (%) and open
    space (m²); the paper suite: obstacle-free and office side by side."""
    if groups:
        panels = {}
        for title, names in groups.items():
            parts = [[n for n in names if _has_floor(conds[n]) == floor] for floor in (False, True)]
            for part in (p for p in parts if p):
                scenarios = ", ".join(dict.fromkeys(conds[n]["scenario"] for n in part))
                panels[f"{title}: {scenarios}" if len(part) < len(names) else title] = part
    else:
        opens = [n for n in conds if n.startswith("open")]
        panels = {"obstacle-free": opens, "office": [n for n in conds if n not in opens]}
    return {t: names for t, names in panels.items() if names}


def _over_time(
    plt: Any, conds: dict[str, Any], panels: dict[str, list[str]], grouped: bool, column: int
) -> Any:
    """The figure of coverage (column 1) or connected fraction (column 2) over time."""
    cols = min(2, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 4.2 * rows), dpi=110, squeeze=False)
    for ax, (title, names) in zip(axes.ravel(), panels.items(), strict=False):
        fraction = grouped and all(_has_floor(conds[n]) for n in names)
        for name in names:
            t, y = _mean_series(conds[name], grouped, fraction, column)
            if column == 2 and len(y) > SMOOTH_S:  # links come and go: show the trend
                y = np.convolve(y, np.ones(SMOOTH_S) / SMOOTH_S, mode="valid")
                t = t[SMOOTH_S - 1 :]
            ax.plot(t, 100 * y if fraction or column == 2 else y, label=name)
        ax.set_xlabel("simulated time (s)")
        if column == 2:
            ax.set_ylabel(f"routers connected to the base (%, {SMOOTH_S} s running mean)")
        elif fraction:
            ax.set_ylabel("coverage (% of floor, mean over seeds)")
        else:
            ax.set_ylabel("coverage (m², mean over seeds)")
        if grouped:
            ax.set_title(title, fontsize=9)
        else:
            ax.set_title(f"coverage over time, {title}")
        ax.legend(fontsize=7 if grouped else 8)
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    fig.tight_layout()
    return fig


def _c_trend(plt: Any, conds: dict[str, Any], title: str, names: list[str]) -> Any:
    """Coverage and minimum connections against c, one line per reading of the table."""
    series: dict[str, list[str]] = {}
    for n in names:
        series.setdefault(re.sub(r"\s*c=\d+", "", n), []).append(n)
    fig, axes2 = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for ax, metric, label in (
        (axes2[0], "coverage_m2", "coverage (m²)"),
        (axes2[1], "min_degree", "minimum connections per robot"),
    ):
        _plot_vs_c(ax, series, conds, metric, "o-")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _plot_vs_c(
    ax: Any, series: dict[str, list[str]], conds: dict[str, Any], metric: str, fmt: str
) -> None:
    """Ours per c (one line per series, mean ± std) and the paper's, where it gives the metric."""
    width = 0.1 * len(series)
    for k, (label, names) in enumerate(series.items()):
        cs = np.array([int(conds[n]["overrides"]["controller.c"]) for n in names], dtype=float)
        ours = [conds[n]["summary"][metric] for n in names]
        shift = -width / 2 + k * 0.1
        ax.errorbar(
            cs + shift,
            [o["mean"] for o in ours],
            [o["std"] for o in ours],
            fmt=fmt,
            capsize=3,
            label=label,
        )
    names = next(iter(series.values()))
    if all(metric in conds[n]["paper"] for n in names):
        cs = np.array([int(conds[n]["overrides"]["controller.c"]) for n in names], dtype=float)
        paper = [conds[n]["paper"][metric] for n in names]
        ax.errorbar(
            cs + width / 2,
            [p[0] for p in paper],
            [p[1] or 0.0 for p in paper],
            fmt="s--",
            capsize=3,
            label="paper",
        )
        ax.set_xticks(cs)
    ax.set_xlabel("c")
