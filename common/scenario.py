"""Scenario configuration: a TOML file validated into typed, frozen objects.

Unknown keys and out-of-range values are errors that name the key (``ScenarioError``). The
built-in scenarios ``open`` and ``office`` ship in ``relayswarm/scenarios/``. Distances that
stand for radio thresholds (S_a, S_d, the random-walk threshold) are given in metres and turned
into dBm with :class:`common.radio.NominalRadio`, as the paper states them.
"""

from __future__ import annotations

import importlib.util
import tomllib
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from common.radio import FREE_SPACE_EXPONENT, NominalRadio

BUILTIN_SCENARIOS = ("open", "office", "corridor", "twocorridor", "lshape")


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the offending key or file."""


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


WALL_MATERIALS_DB = {"light": 3.4, "heavy": 6.9}  # COST 231 multi-wall model, dB per crossing
RADIO_PRESETS_PACKAGE = "relayswarm.radios"  # one TOML file per `--radio NAME`


class RadioConfig(_Frozen):
    """The world's channel: log-distance path loss + multi-wall attenuation + shadowing.

    Shadowing has two parts (worldserver/radio.py): a static, spatially correlated field of
    ``static_sigma_db`` (the building's: fixed for a map and seed, decorrelating over
    ``decorrelation_m`` when either end moves) and a temporal part of ``shadowing_sigma_db``
    drawn afresh per reading. ``preset`` names the `--radio` preset these values came from
    (``relayswarm/radios/NAME.toml``); ``kind`` is the scenario's own values.
    """

    preset: str = Field("kind", description="the --radio preset (relayswarm/radios/NAME.toml)")
    range_m: float = Field(
        20.0,
        gt=0,
        le=10_000,
        description="free-space-equivalent range: sensitivity = nominal (exponent 2) RSSI here, "
        "unless receiver_sensitivity_dbm is given",
    )
    receiver_sensitivity_dbm: float | None = Field(
        None, ge=-150, le=50, description="receiver sensitivity in dBm (None: from range_m)"
    )
    p0_dbm: float = Field(-40.0, ge=-150, le=50, description="RSSI at 1 m")
    path_loss_exponent: float = Field(2.0, ge=1.0, le=6.0)
    wall_attenuation_db: float = Field(
        4.0,
        ge=0,
        le=100,
        description="per wall crossed unless the map says otherwise; dB or a COST 231 material "
        "name (light 3.4, heavy 6.9)",
    )
    shadowing_sigma_db: float = Field(
        2.0, ge=0, le=20, description="temporal shadowing: drawn afresh for every reading"
    )
    static_sigma_db: float = Field(
        0.0, ge=0, le=20, description="static shadowing field (the building's), dB"
    )
    decorrelation_m: float = Field(
        4.0, gt=0, le=1000, description="the static field's correlation length L: exp(-d / L)"
    )
    coverage_grid_m: float = Field(
        1.0, ge=0.1, le=50, description="grid step of the signal-coverage metric"
    )

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, value: str) -> str:
        known = radio_presets()
        if value not in known:
            raise ValueError(f"unknown radio preset {value!r}: use one of {', '.join(known)}")
        return value

    @field_validator("wall_attenuation_db", mode="before")
    @classmethod
    def _wall_material(cls, value: Any) -> Any:
        if isinstance(value, str):
            if value not in WALL_MATERIALS_DB:
                raise ValueError(
                    f"a number of dB or one of {', '.join(WALL_MATERIALS_DB)}, got {value!r}"
                )
            return WALL_MATERIALS_DB[value]
        return value

    def nominal(self) -> NominalRadio:
        """The free-space curve (exponent 2) that turns range_m and the agents' metres into dBm.

        It ignores ``path_loss_exponent`` on purpose (DESIGN section 7); the world's own
        range is :attr:`mean_range_m`.
        """
        return NominalRadio(p0_dbm=self.p0_dbm)

    @property
    def sensitivity_dbm(self) -> float:
        """What a receiver hears down to: receiver_sensitivity_dbm, else nominal RSSI at range_m."""
        if self.receiver_sensitivity_dbm is not None:
            return self.receiver_sensitivity_dbm
        return self.nominal().threshold(self.range_m)

    @property
    def mean_range_m(self) -> float:
        """Distance at which the world's mean channel without walls reaches sensitivity.

        p0 - 10 n log10(d) = sensitivity, with the channel's own exponent n: this is the radius
        of the disc-coverage metric. With the free-space exponent and no
        receiver_sensitivity_dbm it is range_m itself (returned exactly, so the paper's disc
        coverage does not move).
        """
        if self.receiver_sensitivity_dbm is None and self.path_loss_exponent == FREE_SPACE_EXPONENT:
            return self.range_m
        headroom = self.p0_dbm - self.sensitivity_dbm
        return float(10.0 ** (headroom / (10.0 * self.path_loss_exponent)))


class RobotConfig(_Frozen):
    """The simulated robot body and its sensors."""

    radius_m: float = Field(0.2, gt=0, le=5)
    max_speed_mps: float = Field(0.5, gt=0, le=20)
    max_turn_rps: float = Field(1.5, gt=0, le=20)
    proximity_rays: int = Field(16, ge=4, le=360)
    proximity_range_m: float = Field(2.0, gt=0, le=50)
    proximity_noise_m: float = Field(0.02, ge=0, le=1)
    odometry_noise: float = Field(
        0.02, ge=0, le=1, description="std of odometry error per metre / radian moved"
    )
    spawn_spacing_m: float = Field(
        0.6, gt=0, le=50, description="minimum distance between robots at start"
    )
    command_timeout_s: float = Field(
        1.0,
        gt=0,
        le=60,
        description="realtime: a base that has had no command for this long (wall clock) stops",
    )
    spawn_area_per_robot_m2: float | None = Field(
        None,
        gt=0,
        le=10000,
        description="grow the map's spawn area (about its centroid) to at least this much per "
        "robot when it is smaller; unset: the map's spawn as it is",
    )


class ControllerConfig(_Frozen):
    """Everything the agent's controller needs; sent to each agent when it claims its id."""

    c: int = Field(4, ge=1, le=100, description="number of closest neighbours in the force sums")
    closest_rule: Literal["closest-then-filter", "filter-then-closest"] = "closest-then-filter"
    aggregation_m: float = Field(16.0, gt=0, description="S_a as a free-space-equivalent distance")
    dispersion_m: float = Field(15.0, gt=0, description="S_d as a free-space-equivalent distance")
    random_walk_m: float = Field(2.4, gt=0, description="'too close' threshold as a distance")
    p0_dbm: float = Field(
        -40.0, ge=-150, le=50, description="nominal RSSI at 1 m, to turn the distances into dBm"
    )
    bs2: bool = True
    bearing: Literal["pf", "oracle"] = "pf"
    oracle_noise_deg: float = Field(10.0, ge=0, le=180)
    particles: int = Field(128, ge=8, le=4096)
    pf_kernel: Literal["numpy", "numba"] = Field(
        "numpy",
        description="the particle filter's arithmetic: numpy (the reference, bit-identical "
        "runs) or a numba-compiled kernel (agent/pf_numba.py: same random draws, ~1e-12 "
        "different rounding, so runs differ; needs numba installed)",
    )

    @field_validator("pf_kernel")
    @classmethod
    def _kernel_installed(cls, value: str) -> str:
        if value == "numba" and importlib.util.find_spec("numba") is None:
            raise ValueError("'numba' needs numba installed: pip install 'relayswarm[numba]'")
        return value

    bearing_max_neighbours: int | None = Field(
        None,
        ge=1,
        le=5000,
        description="bearings (and the force sums) for the K strongest neighbours only; "
        "None: all. Bounds the agent's work in a crowd; keep K >= c",
    )
    bearing_memory_ticks: int = Field(
        0,
        ge=0,
        le=10000,
        description="pf: keep a forgotten neighbour's filter this many ticks (predicted only), "
        "so it resumes if the neighbour is heard again; 0: drop it with the neighbour table",
    )
    rssi_sigma_db: float = Field(
        3.0, gt=0, le=30, description="RSSI noise the particle filter assumes"
    )
    pf_path_loss_exponent: float = Field(
        FREE_SPACE_EXPONENT,
        ge=1.0,
        le=6.0,
        description="the log-distance exponent the particle filter assumes (2: free space, the "
        "paper); a building's is 3-4. The thresholds' metres stay free-space-equivalent",
    )
    rssi_smoothing: float = Field(0.2, gt=0, le=1, description="EMA weight of a new RSSI reading")
    m_d: float = Field(1.0, gt=0, description="eq. 1 gain")
    m_a: float = Field(1.0, gt=0, description="eq. 2 gain")
    max_speed_mps: float = Field(0.5, gt=0, le=20)
    max_turn_rps: float = Field(1.5, gt=0, le=20)
    force_saturation_db: float = Field(
        1.0, gt=0, description="|F| at which the robot drives at full speed"
    )
    avoid_distance_m: float = Field(0.45, gt=0, description="collision-avoidance trigger range")
    random_walk_duration_s: float = Field(4.0, gt=0)
    acquiescence_threshold: float = Field(
        20.0, gt=0, description="seconds of failed motion that trigger BS2"
    )
    acquiescence_decay_per_s: float = Field(0.5, gt=0, description="drop per second while BS2 runs")
    acquiescence_min_neighbours: int = Field(
        1, ge=0, description="fewer strong neighbours than this resets it"
    )
    wall_follow_curvature: float = Field(
        1.2, ge=0, le=10, description="1/m, towards the followed wall"
    )
    wall_follow_turn_deg: tuple[float, float] = (20.0, 60.0)
    stale_after_s: float = Field(
        1.0, gt=0, description="no observation for this long: command a stop"
    )
    neighbour_timeout_ticks: int = Field(
        3, ge=1, le=1000, description="a neighbour unheard for more ticks is forgotten"
    )
    heading_gain: float = Field(
        2.0, gt=0, le=100, description="1/s, turn rate per radian of heading error"
    )
    acquiescence_growth: float = Field(
        1.0,
        ge=1.0,
        le=10.0,
        description="threshold multiplier after each BS2 episode (1 = the paper; >1 settles)",
    )
    acquiescence_progress_ok: float = Field(
        0.8, gt=0, le=1, description="share of the commanded displacement that is full progress"
    )
    wall_follow_detect_factor: float = Field(
        1.5, ge=1, le=10, description="wall-following sees the wall at this many avoid_distance_m"
    )
    rest_hysteresis_db: float = Field(
        0.0,
        ge=0,
        le=30,
        description="a robot at rest in BS1 moves again only when a neighbour is this many dB "
        "beyond S_d or S_a (agent/settling.py; 0: the paper, no dead band)",
    )
    exploration: Literal["paper", "tether", "anchored"] = Field(
        "paper",
        description="BS2 as in the paper, or tethered: keep every link held at its start "
        "(agent/tether.py), or anchored: always keep a link to a lower id (agent/anchoring.py)",
    )
    tether_margin_db: float = Field(
        2.0, ge=0, le=30, description="a tethered link is lost below S_a minus this"
    )
    # radio presets (relayswarm/radios/*.toml) give the thresholds as link-quality levels in
    # dBm, as a user of a real radio would; when set they replace the metres above
    aggregation_dbm: float | None = Field(None, ge=-150, le=50, description="S_a in dBm")
    dispersion_dbm: float | None = Field(None, ge=-150, le=50, description="S_d in dBm")
    random_walk_dbm: float | None = Field(
        None, ge=-150, le=50, description="'too close' threshold in dBm"
    )
    anchor_link_m: float = Field(
        20.0, gt=0, le=10_000, description="anchored: the link floor as a distance (the range)"
    )
    anchor_margin_sigmas: float = Field(
        2.0,
        ge=0,
        le=10,
        description="anchored: margin above the floor in standard errors of "
        "the link's smoothed RSSI (agent/link_margin.py)",
    )
    anchor_margin_min_db: float = Field(
        1.0, ge=0, le=30, description="anchored: the margin is never thinner than this"
    )
    anchor_hysteresis_db: float = Field(
        1.0, ge=0, le=30, description="anchored: a retreat ends this far above floor + margin"
    )
    anchor_release_s: float = Field(
        20.0, ge=0, le=3600, description="anchored: robot k leaves the spawn at (k - 1) x this"
    )
    anchor_floor_dbm: float | None = Field(
        None, ge=-150, le=50, description="anchored: the link floor in dBm (None: anchor_link_m)"
    )
    anchor_redundancy: int = Field(
        1, ge=1, le=10, description="anchored: lower-id anchors needed before BS2 may start"
    )
    anchor_links: int = Field(
        1,
        ge=1,
        le=10,
        description="anchored: lower-id anchors a robot keeps (robot k: at most k); with 2 the "
        "loss of any one router leaves every robot anchored (agent/anchoring.py)",
    )
    anchor_retreat_speed: float = Field(
        1.0,
        gt=0,
        le=1,
        description="anchored: a retreat while some lower-id link is still above the floor "
        "drives at this share of the top speed, so its followers, retreating at full speed "
        "once cut off, catch up (agent/anchoring.py; 1: off)",
    )
    anchor_disperse_from_lower: bool = Field(
        False,
        description="anchored: dispersion (eq. 1) pushes a robot away from lower ids only, so a "
        "deeper robot never pushes its anchor back towards the base (agent/behaviour_sets.py)",
    )
    anchor_aggregate_to_lower: bool = Field(
        False,
        description="anchored: aggregation (eq. 2) pulls a robot towards lower ids only, so a "
        "robot is never drawn back by those that follow it (agent/behaviour_sets.py)",
    )
    anchor_follow_newest: bool = Field(
        False,
        description="anchored, with anchor_aggregate_to_lower: eq. 2 pulls towards the newest "
        "lower id whose link level (agent/reception.py) is at the link floor alone, so a robot "
        "settles beyond the router placed just before it (agent/chain.py)",
    )
    anchor_pass_cone_deg: float | None = Field(
        None,
        gt=0,
        le=90,
        description="anchored, with anchor_follow_newest: a leaf (no higher id heard at the "
        "link floor) whose newest lower id lies within this many degrees of the direction away "
        "from its own start point (odometry) drives past it, so the chain grows outwards "
        "instead of folding back (agent/passing.py; None: off)",
    )
    anchor_inward_bearings: bool = Field(
        False,
        description="anchored, with anchor_disperse_from_lower and anchor_aggregate_to_lower: "
        "each lower id is taken to lie towards the robot's own start point (odometry), not "
        "where the particle filter puts it, so eq. 1 pushes outwards and eq. 2 pulls back; no "
        "filter runs. For channels with static shadowing, where the filter's bearings are near "
        "random (agent/inward.py)",
    )
    anchor_leaf_explore: bool = Field(
        False,
        description="anchored: a robot at rest that hears no higher id at or above the link "
        "floor (nobody's anchor) builds acquiescence as if blocked, so the network's leaves "
        "keep exploring (agent/leaf.py)",
    )
    anchor_bs2_leaves_only: bool = Field(
        False,
        description="anchored: only a leaf (no higher id heard at the link floor) may start "
        "BS2, so nobody's anchor wanders off (agent/leaf.py)",
    )
    anchor_detour_s: float = Field(
        0.0,
        ge=0,
        le=3600,
        description="anchored: a retreat blocked for 10 s follows the wall for up to this long "
        "(agent/detour.py; 0: off)",
    )
    anchor_way_out_s: float = Field(
        0.0,
        ge=0,
        le=3600,
        description="anchored, with anchor_disperse_from_lower: a push outwards (eq. 1) that "
        "gets no farther from the robot's start for 10 s follows the wall for up to this long, "
        "until it is 1 m farther out (agent/way_out.py; 0: off)",
    )
    anchor_way_out_leaves_only: bool = Field(
        False,
        description="anchored, with anchor_way_out_s: only a leaf (no higher id heard at the "
        "link floor, agent/leaf.py) takes the way out, so nobody's anchor leaves along a wall",
    )
    anchor_cliff_s: float = Field(
        0.0,
        ge=0,
        le=36_000,
        description="anchored: where a retreat starts soon after eq. 1 moved the robot is "
        "marked for this long, and eq. 1 rests within 1.5 m of a mark unless the robot is a "
        "leaf, so a router is not pushed back over the edge where its anchor link fell away "
        "(agent/cliff.py; 0: off)",
    )
    bearing_lower_ids_only: bool = Field(
        False,
        description="anchored, with anchor_disperse_from_lower and anchor_aggregate_to_lower: "
        "estimate bearings of lower ids only, the only ones a force reads (fewer filters to run; "
        "its random draws change, so results differ from the default)",
    )
    anchor_reception_window_ticks: int = Field(
        25,
        ge=1,
        le=10_000,
        description="anchored: ticks over which a link's share of ticks heard is averaged "
        "(agent/reception.py: a link heard seldom is weak whatever its RSSI)",
    )

    @model_validator(mode="after")
    def _thresholds_ordered(self) -> ControllerConfig:
        if not self.random_walk_m < self.dispersion_m <= self.aggregation_m:
            raise ValueError(
                "thresholds must satisfy random_walk_m < dispersion_m <= aggregation_m, got "
                f"{self.random_walk_m}, {self.dispersion_m}, {self.aggregation_m}"
            )
        s_a, s_d, s_rw = self.thresholds_dbm()
        if not s_rw > s_d >= s_a:
            raise ValueError(
                "thresholds in dBm must satisfy random_walk > dispersion >= aggregation, got "
                f"{s_rw:g}, {s_d:g}, {s_a:g}"
            )
        if self.bearing_lower_ids_only and not (
            self.exploration == "anchored"
            and self.anchor_disperse_from_lower
            and self.anchor_aggregate_to_lower
        ):
            raise ValueError(
                "bearing_lower_ids_only needs exploration = 'anchored' with "
                "anchor_disperse_from_lower and anchor_aggregate_to_lower: otherwise the "
                "forces read the bearings of higher ids too"
            )
        if self.anchor_pass_cone_deg is not None and not (
            self.exploration == "anchored"
            and self.anchor_aggregate_to_lower
            and self.anchor_follow_newest
        ):
            raise ValueError(
                "anchor_pass_cone_deg needs exploration = 'anchored' with "
                "anchor_aggregate_to_lower and anchor_follow_newest: it reads the newest lower id"
            )
        if self.anchor_inward_bearings and not (
            self.exploration == "anchored"
            and self.anchor_disperse_from_lower
            and self.anchor_aggregate_to_lower
        ):
            raise ValueError(
                "anchor_inward_bearings needs exploration = 'anchored' with "
                "anchor_disperse_from_lower and anchor_aggregate_to_lower: only lower ids lie "
                "towards the start"
            )
        if self.anchor_way_out_s > 0 and not (
            self.exploration == "anchored" and self.anchor_disperse_from_lower
        ):
            raise ValueError(
                "anchor_way_out_s needs exploration = 'anchored' with anchor_disperse_from_lower: "
                "only a push away from the routers before a robot is a push outwards"
            )
        if self.anchor_way_out_leaves_only and self.anchor_way_out_s == 0:
            raise ValueError("anchor_way_out_leaves_only needs anchor_way_out_s > 0")
        if self.anchor_cliff_s > 0 and self.exploration != "anchored":
            raise ValueError(
                "anchor_cliff_s needs exploration = 'anchored': only the anchored mode retreats"
            )
        if self.anchor_inward_bearings and self.anchor_pass_cone_deg is not None:
            raise ValueError(
                "anchor_pass_cone_deg cannot go with anchor_inward_bearings: the newest lower id "
                "would always lie behind, never in the cone outwards"
            )
        lo, hi = self.wall_follow_turn_deg
        if not 0 <= lo <= hi <= 180:
            raise ValueError(
                "wall_follow_turn_deg must be [low, high] with 0 <= low <= high <= 180"
            )
        return self

    def thresholds_dbm(self) -> tuple[float, float, float]:
        """(S_a, S_d, S_rw) in dBm: the dBm fields where given, else the metres made nominal."""
        radio = NominalRadio(p0_dbm=self.p0_dbm)

        def level(dbm: float | None, metres: float) -> float:
            return radio.threshold(metres) if dbm is None else dbm

        return (
            level(self.aggregation_dbm, self.aggregation_m),
            level(self.dispersion_dbm, self.dispersion_m),
            level(self.random_walk_dbm, self.random_walk_m),
        )


class Scenario(_Frozen):
    name: str = "custom"
    map: str = Field("office", description="a built-in map name or a path to a GeoJSON file")
    robots: int = Field(20, ge=1, le=5000)
    seed: int = Field(1, ge=0, le=2**32 - 1)
    dt_s: float = Field(0.1, gt=0, le=5)
    max_time_s: float = Field(6000.0, gt=0)
    mode: Literal["lockstep", "realtime"] = "lockstep"
    realtime_factor: float = Field(
        1.0, gt=0, le=1000, description="sim seconds per wall second in realtime mode"
    )
    settle_window_s: float = Field(
        600.0, gt=0, description="coverage flat for this long ends the run"
    )
    settle_tolerance: float = Field(
        0.01, ge=0, le=1, description="relative coverage change that counts as flat"
    )
    min_time_s: float = Field(60.0, ge=0, description="never settle before this")
    lockstep_timeout_s: float = Field(
        5.0, gt=0, description="bounded wait for a robot's command each tick"
    )
    radio: RadioConfig = RadioConfig()
    robot: RobotConfig = RobotConfig()
    controller: ControllerConfig = ControllerConfig()

    @model_validator(mode="after")
    def _controller_matches_world(self) -> Scenario:
        if self.controller.p0_dbm != self.radio.p0_dbm:
            raise ValueError(
                "controller.p0_dbm must equal radio.p0_dbm (both sides share the nominal model)"
            )
        return self

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A copy with dotted-key overrides ({"controller.c": 2, "robots": 6}), validated again."""
        data = self.model_dump()
        for dotted, value in overrides.items():
            if value is None:
                continue
            node = data
            *path, last = dotted.split(".")
            for part in path:
                node = node[part]
            if last not in node:
                raise ScenarioError(f"unknown scenario key {dotted!r}")
            node[last] = value
        return from_dict(data, source="overrides")


def _format(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    # a key is printed as written unless it would break the one-line message (a newline in it)
    loc = ".".join(str(p) if str(p).isprintable() else repr(p) for p in first["loc"])
    loc = loc or "(top level)"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    return f"{source}: {loc}: {' '.join(msg.split())}"


# the controller keys a radio preset may set (reset to their defaults when --radio switches)
PRESET_CONTROLLER_KEYS = ("p0_dbm", "aggregation_dbm", "dispersion_dbm", "random_walk_dbm")


@cache
def radio_presets() -> tuple[str, ...]:
    """The names `--radio` accepts: one TOML file each in relayswarm/radios/."""
    folder = resources.files(RADIO_PRESETS_PACKAGE)
    return tuple(
        sorted(f.name[: -len(".toml")] for f in folder.iterdir() if f.name.endswith(".toml"))
    )


def radio_preset(name: str) -> dict[str, dict[str, Any]]:
    """A preset's ``[radio]`` and ``[controller]`` tables; an unknown name lists the known ones."""
    known = radio_presets()
    if name not in known:
        raise ScenarioError(f"unknown radio preset {name!r}: use one of {', '.join(known)}")
    text = resources.files(RADIO_PRESETS_PACKAGE).joinpath(f"{name}.toml").read_text()
    data = tomllib.loads(text)
    return {"radio": dict(data.get("radio", {})), "controller": dict(data.get("controller", {}))}


def _with_preset(data: dict[str, Any], own: dict[str, Any]) -> dict[str, Any]:
    """A loaded scenario with the preset its ``radio.preset`` names filled in.

    The preset's values replace what the scenario inherited (its base chain, the defaults);
    the keys the file itself writes in ``[radio]`` and ``[controller]`` (``own``, the file's
    own tables before inheritance) still win, so a file can start from a preset and change
    one figure. Without a named preset the data is returned as it is.
    """
    radio = data.get("radio")
    if not isinstance(radio, dict) or not isinstance(radio.get("preset"), str):
        return data  # no preset named (or not a name: validation says what is wrong)
    preset = radio_preset(radio["preset"])
    out = dict(data)
    for table in ("radio", "controller"):
        mine = own.get(table) if isinstance(own.get(table), dict) else {}
        have = data.get(table, {})
        if isinstance(have, dict):
            out[table] = have | preset[table] | mine
    return out


def with_radio(sc: Scenario, name: str) -> Scenario:
    """`--radio NAME`: the scenario with that preset's channel and controller thresholds.

    The scenario's own preset is left as it is (so `--radio kind` on a built-in scenario is
    exactly that scenario); another one replaces the whole ``[radio]`` table (the preset over
    the defaults) and the controller keys presets set (:data:`PRESET_CONTROLLER_KEYS`).
    """
    preset = radio_preset(name)
    if name == sc.radio.preset:
        return sc
    data = sc.model_dump()
    data["radio"] = {"preset": name} | preset["radio"]
    defaults = ControllerConfig().model_dump()
    data["controller"] |= {k: defaults[k] for k in PRESET_CONTROLLER_KEYS}
    data["controller"] |= preset["controller"]
    return from_dict(data, source=f"radio preset {name!r}")


def from_dict(data: dict[str, Any], source: str = "scenario") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(_format(err, source)) from None


MAX_INHERITANCE_DEPTH = 16


def load(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a TOML file by path; ``base`` inherits (_load_data)."""
    data, source = _load_data(name_or_path, ())
    text, _, _ = _read(name_or_path, None)
    try:
        data = _with_preset(data, tomllib.loads(text))
    except ScenarioError as err:
        raise ScenarioError(f"{source}: radio.preset: {err}") from None
    return from_dict(data, source)


def _read(name_or_path: str, relative_to: Path | None) -> tuple[str, str, str]:
    """(TOML text, source for messages, identity for cycle checks) of a scenario reference."""
    if name_or_path in BUILTIN_SCENARIOS:
        text = resources.files("relayswarm.scenarios").joinpath(f"{name_or_path}.toml").read_text()
        return text, f"built-in scenario {name_or_path!r}", f"builtin:{name_or_path}"
    path = Path(name_or_path)
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    if path.suffix != ".toml":
        raise ScenarioError(
            f"unknown scenario {name_or_path!r}: "
            f"use one of {', '.join(BUILTIN_SCENARIOS)} or a .toml file"
        )
    if not path.is_file():
        raise ScenarioError(f"scenario file {path} does not exist")
    return path.read_text(encoding="utf-8", errors="replace"), str(path), str(path.resolve())


def _load_data(
    name_or_path: str, chain: tuple[str, ...], relative_to: Path | None = None
) -> tuple[dict[str, Any], str]:
    """The scenario's table with its ``base`` chain merged in: each file overrides its base.

    ``base`` names a built-in scenario or a .toml path (relative to the file that names it);
    tables merge key by key, anything else replaces. A cycle or an unknown base is one error.
    """
    text, source, identity = _read(name_or_path, relative_to)
    if identity in chain:
        raise ScenarioError(f"{source}: base cycle: {' -> '.join((*chain, identity))}")
    if len(chain) >= MAX_INHERITANCE_DEPTH:
        raise ScenarioError(f"{source}: more than {MAX_INHERITANCE_DEPTH} levels of base")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{source}: not valid TOML: {err}") from None
    base = data.pop("base", None)
    if base is None:
        return data, source
    if not isinstance(base, str):
        raise ScenarioError(f"{source}: base: must be a scenario name or a .toml path")
    here = None if identity.startswith("builtin:") else Path(identity).parent
    try:
        inherited, _ = _load_data(base, (*chain, identity), here)
    except ScenarioError as err:
        if "base cycle" in str(err) or str(err).startswith(source):
            raise
        raise ScenarioError(f"{source}: base: {err}") from None
    return _merge(inherited, data), source


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out
