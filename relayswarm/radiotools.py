"""`relayswarm radio fit` and `radio show`: fit a building's channel from a survey; look at it.

fit (issue 12, DESIGN section 3): a survey CSV ``x,y,ap_x,ap_y,rssi_dbm`` (one row per sample,
metres in the map's frame; optional ``ap``, ``sample``, ``los``) ->

1. least squares ``rssi = p0 - 10 n log10(d) - w * walls + e`` (``walls``: the map's walls the
   segment AP-point crosses, each once, as the world counts them; without a map, no ``w``),
   standard errors: the larger of the fit's covariance and a bootstrap over the APs (the
   residuals are correlated around each AP, so the covariance alone is optimistic: with 10
   APs on the office floor, n scatters by about 0.25 from one building to the next);
2. the temporal sigma: the pooled standard deviation of repeated samples of one (point, AP);
3. the static sigma: the spread of the per-(point, AP) mean residuals, less what is left of
   the temporal part in a mean of k samples (sigma_t^2 / k);
4. the decorrelation length L: for each AP, the correlation of the static residuals of two
   receiver points against their separation, in 1 m bins up to 20 m, fitted by
   ``exp(-d / L)`` (weighted least squares, pairs per bin as weights);
5. uncertainties of 2-4 by a bootstrap over the surveyed points (100 resamples).

Rows that cannot be used (a missing or non-numeric field, a non-finite value, an AP at the
point itself) are counted and named in one line; a file with no usable survey exits 2 with one
line. The result prints as a ``[radio]`` table and ``--out`` writes it as TOML in the
scenario's own keys (``p0_dbm``, ``path_loss_exponent``, ``wall_attenuation_db``,
``static_sigma_db``, ``decorrelation_m``, ``shadowing_sigma_db``).

show: a PNG of the mean RSSI from one point over a map with a preset's channel (walls,
exponent and the static field the world would use for that map and seed).
"""

from __future__ import annotations

import csv
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

REQUIRED = ("x", "y", "ap_x", "ap_y", "rssi_dbm")
OPTIONAL = ("ap", "sample", "los")
MIN_ROWS = 10
BIN_M = 1.0
MAX_LAG_M = 20.0
BOOTSTRAP = 100
_NAMED_BAD_ROWS = 5

radio_app = typer.Typer(help="The building's radio: fit it from a survey, look at it.")


class SurveyError(ValueError):
    """A survey that cannot be used at all: one line, exit 2."""


@dataclass(frozen=True)
class Survey:
    point: np.ndarray  # (K, 2) receiver positions
    ap: np.ndarray  # (K, 2) access point positions
    rssi: np.ndarray  # (K,) dBm
    bad: tuple[str, ...]  # "row N (why)" for each row left out

    def __len__(self) -> int:
        return len(self.rssi)


def read_survey(path: Path) -> Survey:
    """The usable rows of a survey CSV; bad rows are listed, an unusable file raises."""
    try:
        with path.open(newline="", encoding="utf-8", errors="replace") as f:
            reader = csv.DictReader(f)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in REQUIRED if c not in header]
            if missing:
                raise SurveyError(
                    f"{path}: the header lacks {', '.join(missing)} "
                    f"(needs {','.join(REQUIRED)}; optional {', '.join(OPTIONAL)})"
                )
            reader.fieldnames = header
            rows, bad = [], []
            for n, row in enumerate(reader, start=2):  # line 1 is the header
                why = _row_problem(row)
                if why:
                    bad.append(f"row {n} ({why})")
                else:
                    rows.append([float(row[c]) for c in REQUIRED])
    except OSError as err:
        raise SurveyError(f"cannot read survey {path}: {err.strerror or err}") from None
    except csv.Error as err:
        raise SurveyError(f"{path}: not a CSV file: {err}") from None
    if len(rows) < MIN_ROWS:
        raise SurveyError(
            f"{path}: {len(rows)} usable rows of {len(rows) + len(bad)}, "
            f"a fit needs at least {MIN_ROWS}"
        )
    a = np.array(rows)
    return Survey(a[:, 0:2], a[:, 2:4], a[:, 4], tuple(bad))


def _row_problem(row: dict[str, str | None]) -> str | None:
    if None in row:
        return "more fields than the header"
    values = []
    for c in REQUIRED:
        raw = row.get(c)
        if raw is None or not raw.strip():
            return f"{c} missing"
        try:
            v = float(raw)
        except ValueError:
            return f"{c} {raw.strip()[:20]!r} is not a number"
        if not math.isfinite(v):
            return f"{c} is {raw.strip()}"
        values.append(v)
    if math.hypot(values[0] - values[2], values[1] - values[3]) < 0.1:
        return "the point is at the access point"
    if not -200 <= values[4] <= 50:
        return f"rssi_dbm {values[4]:g} is not a received power"
    return None


def walls_crossed(points: np.ndarray, aps: np.ndarray, map_path: str) -> np.ndarray:
    """How many of the map's walls each segment AP-point crosses (each wall once)."""
    import shapely

    from worldserver.maps import load_map

    solids = [s.footprint for s in load_map(map_path).solids if s.kind == "wall"]
    if not solids:
        return np.zeros(len(points))
    geoms = np.array(solids, dtype=object)
    shapely.prepare(geoms)
    tree = shapely.STRtree(geoms)
    lines = shapely.linestrings(np.stack([aps, points], axis=1))
    li, si = tree.query(lines)
    hit = shapely.intersects(geoms[si], lines[li])
    return np.bincount(li[hit], minlength=len(points)).astype(float)


@dataclass(frozen=True)
class Fit:
    p0_dbm: tuple[float, float]  # (value, standard error)
    exponent: tuple[float, float]
    wall_db: tuple[float, float] | None
    static_sigma_db: tuple[float, float]
    decorrelation_m: tuple[float, float] | None
    temporal_sigma_db: tuple[float, float] | None
    rows: int
    links: int  # distinct (point, AP)

    def toml(self) -> str:
        def line(key: str, v: tuple[float, float] | None, what: str) -> str:
            if v is None:
                return f"# {key}: not measurable from this survey ({what})"
            return f"{key} = {v[0]:.3f}  # +- {v[1]:.3f} ({what})"

        return "\n".join(
            [
                f"# relayswarm radio fit: {self.rows} samples, {self.links} point-AP links",
                "[radio]",
                line("p0_dbm", self.p0_dbm, "RSSI at 1 m"),
                line("path_loss_exponent", self.exponent, "least squares"),
                line("wall_attenuation_db", self.wall_db, "per wall crossed; needs --map"),
                line("static_sigma_db", self.static_sigma_db, "static residual"),
                line("decorrelation_m", self.decorrelation_m, "exp(-d / L) of the residuals"),
                line("shadowing_sigma_db", self.temporal_sigma_db, "repeated samples"),
                "# receiver_sensitivity_dbm = -85.0  # your radio's data sheet, not a survey's",
                "",
                "[controller]",
                f"p0_dbm = {self.p0_dbm[0]:.3f}  # the agents' nominal model shares P(1 m)",
            ]
        )


def _fit_path_loss(
    s: Survey, walls: np.ndarray | None, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least squares of P(1 m), the exponent (and dB per wall): design, coefficients, their
    errors (the larger of the covariance and an AP bootstrap), residuals."""
    d = np.hypot(*(s.point - s.ap).T)
    cols = [np.ones(len(s)), -10.0 * np.log10(d)]
    if walls is not None and walls.any():
        cols.append(-walls)
    a = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(a, s.rssi, rcond=None)
    resid = s.rssi - a @ coef
    dof = max(len(s) - a.shape[1], 1)
    cov = np.linalg.pinv(a.T @ a) * float(resid @ resid) / dof
    err = np.sqrt(np.diag(cov))
    if np.linalg.matrix_rank(a) < a.shape[1]:
        raise SurveyError("the survey cannot separate distance from walls (all links alike)")
    # The residuals are spatially correlated (that is the model), so the covariance above is
    # too optimistic: links near one AP share its field. A bootstrap over the APs (clusters)
    # gives the honest spread; the larger of the two is reported.
    ap_ids, ap_of_row = np.unique(s.ap, axis=0, return_inverse=True)
    ap_of_row = ap_of_row.ravel()
    if len(ap_ids) >= 5:
        rng_ap = np.random.default_rng(seed + 1)
        coefs = []
        for _ in range(BOOTSTRAP):
            draws = rng_ap.multinomial(len(ap_ids), np.full(len(ap_ids), 1.0 / len(ap_ids)))
            sw = np.sqrt(draws[ap_of_row].astype(float))
            coefs.append(np.linalg.lstsq(a * sw[:, None], s.rssi * sw, rcond=None)[0])
        err = np.maximum(err, np.std(coefs, axis=0))
    return a, coef, err, resid


def fit_survey(s: Survey, walls: np.ndarray | None, seed: int = 0) -> Fit:
    """Every figure of the model from one survey (see the module docstring)."""
    a, coef, err, resid = _fit_path_loss(s, walls, seed)

    # per (point, AP) link: mean residual, sample count, within spread
    key = np.column_stack([s.point, s.ap])
    uniq, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    mean = np.bincount(inv, weights=resid) / count
    within = np.bincount(inv, weights=(resid - mean[inv]) ** 2)
    repeated = (count > 1).any()
    temporal_var = within.sum() / (count - 1).sum() if repeated else 0.0
    points, point_of = np.unique(uniq[:, 0:2], axis=0, return_inverse=True)
    point_of = point_of.ravel()
    pairs = _lag_pairs(uniq)

    def static_and_length(w: np.ndarray) -> tuple[float, float | None, float]:
        """Static sigma, L and temporal sigma with weights ``w`` per link (a bootstrap draw)."""
        total = w.sum()
        mu = float(w @ mean) / total
        var = float(w @ (mean - mu) ** 2) / total - float(w @ (temporal_var / count)) / total
        var = max(var, 0.0)
        t = float(w @ within) / max(float(w @ (count - 1)), 1.0)
        return math.sqrt(var), _length(pairs, w, mean - mu, var), math.sqrt(t)

    sigma, length, temporal_sd = static_and_length(np.ones(len(uniq)))
    rng = np.random.default_rng(seed)
    boot = []  # bootstrap over the surveyed receiver points (all the links of a drawn point)
    for _ in range(BOOTSTRAP):
        draws = rng.multinomial(len(points), np.full(len(points), 1.0 / len(points)))
        boot.append(static_and_length(draws[point_of].astype(float)))
    b = np.array([[x if x is not None else np.nan for x in row] for row in boot])
    wall = (float(coef[2]), float(err[2])) if a.shape[1] == 3 else None
    return Fit(
        p0_dbm=(float(coef[0]), float(err[0])),
        exponent=(float(coef[1]), float(err[1])),
        wall_db=wall,
        static_sigma_db=(sigma, float(np.nanstd(b[:, 0]))),
        decorrelation_m=None if length is None else (length, float(np.nanstd(b[:, 1]))),
        temporal_sigma_db=(temporal_sd, float(np.std(b[:, 2]))) if repeated else None,
        rows=len(s),
        links=len(uniq),
    )


def _lag_pairs(links: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, bin): pairs of links to the same AP whose receivers are 0-MAX_LAG_M apart."""
    from scipy.spatial import cKDTree

    out_i, out_j, out_b = [], [], []
    aps, ap_of = np.unique(links[:, 2:4], axis=0, return_inverse=True)
    ap_of = ap_of.ravel()
    for k in range(len(aps)):
        at = np.flatnonzero(ap_of == k)
        if len(at) < 2:
            continue
        p = links[at, 0:2]
        ij = cKDTree(p).query_pairs(MAX_LAG_M, output_type="ndarray")
        sep = np.hypot(*(p[ij[:, 0]] - p[ij[:, 1]]).T)
        keep = (sep > 0) & (sep < MAX_LAG_M)
        out_i.append(at[ij[keep, 0]])
        out_j.append(at[ij[keep, 1]])
        out_b.append((sep[keep] / BIN_M).astype(int))
    if not out_i:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_b)


def _length(
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray], w: np.ndarray, r: np.ndarray, var: float
) -> float | None:
    """L of exp(-d / L) fitted to the residuals' correlation against receiver separation."""
    i, j, b = pairs
    nbins = int(MAX_LAG_M / BIN_M)
    if var <= 0 or not len(i):
        return None
    pw = w[i] * w[j]
    num = np.bincount(b, weights=pw * r[i] * r[j], minlength=nbins)
    cnt = np.bincount(b, weights=pw, minlength=nbins)
    use = cnt >= 10
    if use.sum() < 3:
        return None
    centre = (np.arange(nbins) + 0.5) * BIN_M
    rho = num[use] / cnt[use] / var
    from scipy.optimize import curve_fit

    try:
        (length,), _ = curve_fit(
            lambda d, length: np.exp(-d / length),
            centre[use],
            rho,
            p0=(4.0,),
            sigma=1.0 / np.sqrt(cnt[use]),
            bounds=(0.05, 1000.0),
        )
    except (RuntimeError, ValueError):
        return None
    return float(length)


def _usage(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


@radio_app.command("fit")
def fit_command(
    survey: Annotated[Path, typer.Argument(help="CSV: x,y,ap_x,ap_y,rssi_dbm[,ap,sample,los]")],
    map_ref: Annotated[
        str | None, typer.Option("--map", help="count the walls each link crosses (GeoJSON)")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="write the [radio] table as TOML here")
    ] = None,
) -> None:
    """Fit P(1 m), n, dB per wall, static sigma and L, temporal sigma from a survey."""
    from worldserver.maps import MapError

    try:
        s = read_survey(survey)
        walls = walls_crossed(s.point, s.ap, map_ref) if map_ref is not None else None
        result = fit_survey(s, walls)
    except SurveyError as err:
        raise _usage(str(err)) from None
    except MapError as err:
        raise _usage(str(err)) from None
    if s.bad:
        named = ", ".join(s.bad[:_NAMED_BAD_ROWS])
        more = f" and {len(s.bad) - _NAMED_BAD_ROWS} more" if len(s.bad) > _NAMED_BAD_ROWS else ""
        typer.echo(f"skipped {len(s.bad)} bad rows: {named}{more}", err=True)
    text = result.toml()
    typer.echo(text)
    if out is not None:
        out.write_text(text + "\n")
        typer.echo(f"wrote {out}", err=True)


def _parse_at(at: str) -> tuple[float, float]:
    parts = at.split(",")
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--at {at!r} must be X,Y in metres, e.g. 10,15") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"--at {at!r} must be finite")
    return x, y


@radio_app.command("show")
def show_command(
    map_ref: Annotated[str, typer.Option("--map", help="a built-in map name or a GeoJSON file")],
    radio: Annotated[str, typer.Option("--radio", help="the channel preset")] = "kind",
    at: Annotated[str, typer.Option("--at", help="X,Y of the transmitter, metres")] = "",
    seed: Annotated[int, typer.Option(min=0, max=2**32 - 1, help="the run seed")] = 1,
    scenario: Annotated[str, typer.Option(help="the scenario the preset applies to")] = "office",
    out: Annotated[Path | None, typer.Option("--out", help="PNG file")] = None,
) -> None:
    """A PNG of the mean RSSI from one point: what the channel does in a building."""
    from common import scenario as scen
    from worldserver.maps import MapError, load_map

    try:
        x, y = _parse_at(at)
        sc = scen.with_radio(scen.load(scenario).with_overrides(map=map_ref, seed=seed), radio)
        world_map = load_map(sc.map)
        if world_map.boundary is not None:
            import shapely

            if not shapely.contains_xy(world_map.boundary, x, y):
                raise ValueError(f"--at {x:g},{y:g} is outside the map's boundary")
    except (ValueError, MapError) as err:  # ScenarioError is a ValueError
        raise _usage(str(err)) from None
    path = out or Path(f"radio-{radio}-{x:g}_{y:g}.png")
    show_png(path, sc, world_map, (x, y))
    typer.echo(f"wrote {path}")


def show_png(path: Path, sc, world_map, at: tuple[float, float]) -> None:
    """The map, the mean RSSI from ``at`` on the scenario's grid, the sensitivity contour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon

    from relayswarm.plot import draw_signal
    from worldserver.metrics import SignalMap, grid_points
    from worldserver.radio import Channel

    seed = [sc.seed, 3, zlib.crc32(world_map.name.encode())]  # as World does
    ch = Channel(sc.radio, list(world_map.solids), seed)
    src = np.array([at])
    x, y, inside = grid_points(
        world_map.boundary, src, ch.max_mean_distance_m, sc.radio.coverage_grid_m
    )
    gx, gy = np.meshgrid(x, y)
    rssi = np.full(inside.size, np.nan)
    cells = np.flatnonzero(inside.ravel())
    pts = np.column_stack([gx.ravel()[cells], gy.ravel()[cells]])
    rssi[cells] = ch.mean_from(src, pts)[0]
    grid = rssi.reshape(inside.shape)
    sm = SignalMap(x, y, inside, grid, grid, ch.sensitivity_dbm, 0.0, None)
    width = 11.0
    aspect = (y[-1] - y[0]) / max(x[-1] - x[0], 1e-6)
    fig, ax = plt.subplots(figsize=(width, max(3.5, min(11.0, width * aspect + 1.0))), dpi=110)
    draw_signal(ax, sm, label="from the transmitter")
    for solid in world_map.solids:
        colour = "dimgray" if solid.kind == "wall" else "saddlebrown"
        coords = np.asarray(solid.footprint.exterior.coords)
        ax.add_patch(MplPolygon(coords, fc=colour, ec=colour, lw=0.5))
    if world_map.boundary is not None:
        coords = np.asarray(world_map.boundary.exterior.coords)
        ax.add_patch(MplPolygon(coords, fill=False, lw=1.5, ec="black"))
    ax.plot(*at, marker="*", ms=14, color="red", ls="none")
    r = sc.radio
    ax.set_title(
        f"{world_map.name}, radio {r.preset}: p0 {r.p0_dbm:g} dBm, n {r.path_loss_exponent:g}, "
        f"walls {r.wall_attenuation_db:g} dB, static {r.static_sigma_db:g} dB / "
        f"{r.decorrelation_m:g} m, seed {sc.seed}; white: sensitivity {ch.sensitivity_dbm:.1f} dBm",
        fontsize=9,
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
