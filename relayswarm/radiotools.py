"""`relayswarm radio fit` and `radio show`: fit a building's channel from a survey; look at it.

fit (issue 12, DESIGN section 3): a survey CSV ``x,y,ap_x,ap_y,rssi_dbm`` (one row per sample,
metres in the map's frame; optional ``ap``, ``sample``, ``los``) ->

1. least squares ``rssi = p0 - 10 n log10(d) - w * walls + e`` (``walls``: the map's walls the
   segment AP-point crosses, each once, as the world counts them; without a map, no ``w``);
2. the temporal sigma: the pooled standard deviation of repeated samples of one (point, AP);
3. the static sigma: the spread of the per-(point, AP) mean residuals, less what is left of
   the temporal part in a mean of k samples (sigma_t^2 / k);
4. the decorrelation length L: for each AP, the correlation of the static residuals of two
   receiver points against their separation, in 1 m bins up to 20 m, fitted by
   ``exp(-d / L)`` (weighted least squares, pairs per bin as weights);
5. uncertainties of 1-4 by a parametric bootstrap: 100 surveys at the survey's own links,
   their residual drawn from the fitted model (the world's own static field
   :class:`~worldserver.field.ShadowField` with the fitted sigma and L, plus the temporal
   sigma per sample), fitted again by 1-4; each error is the spread of its figure over them
   (for 1, at least the fit's covariance). The residuals are correlated (links near one AP,
   and APs closer than a few L, share the building's field), which a covariance or a
   bootstrap over APs or points cannot know; the simulation knows it by construction. On
   surveys drawn from known channels, 95-100 % of the fits of p0 and n land within twice
   their reported error (80-100 % for sigma and L), the median error 0.8-1.6 x the RMS
   error actually made (tests/test_radio_fit.py, test_reported_errors_are_honest_...; the
   bootstraps before gave 65 % for n). Without a measurable L the static part is simulated
   uncorrelated (optimistic if it is not).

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
BOOTSTRAP = 100  # simulated surveys for the errors
_SIM_BLOCK = 1 << 20  # point-AP field values per block of a simulated survey
_SIM_CHUNK = 20  # simulated surveys fitted at once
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
    s: Survey, walls: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least squares of P(1 m), the exponent (and dB per wall): design, coefficients, their
    errors from the fit's covariance (a floor: these residuals are correlated, see
    :func:`_simulate`), residuals."""
    d = np.hypot(*(s.point - s.ap).T)
    cols = [np.ones(len(s)), -10.0 * np.log10(d)]
    if walls is not None and walls.any():
        cols.append(-walls)
    a = np.column_stack(cols)
    if np.linalg.matrix_rank(a) < a.shape[1]:
        raise SurveyError("the survey cannot separate distance from walls (all links alike)")
    coef, *_ = np.linalg.lstsq(a, s.rssi, rcond=None)
    resid = s.rssi - a @ coef
    dof = max(len(s) - a.shape[1], 1)
    cov = np.linalg.pinv(a.T @ a) * float(resid @ resid) / dof
    return a, coef, np.sqrt(np.diag(cov)), resid


class _Links:
    """The survey's distinct (point, AP) links, and the residual statistics of steps 2-4."""

    def __init__(self, s: Survey) -> None:
        from scipy import sparse

        key = np.column_stack([s.point, s.ap])
        self.uniq, inv, self.count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        self.inv = inv.ravel()
        self.repeated = bool((self.count > 1).any())
        k = len(self.uniq)
        self._mean = sparse.csr_array(  # the per-link mean of a per-row array, as a product
            (1.0 / self.count[self.inv], (self.inv, np.arange(len(s)))), shape=(k, len(s))
        )
        i, j, b = _lag_pairs(self.uniq)
        nbins = int(MAX_LAG_M / BIN_M)
        self._bins = [  # pair (i, j) of each lag bin, so the bin's sum of r_i r_j is r.(B r)
            sparse.csr_array((np.ones(int(n.sum())), (i[n], j[n])), shape=(k, k))
            for n in (b == m for m in range(nbins))
        ]
        self._pairs = np.bincount(b, minlength=nbins).astype(float)

    def stats(self, resid: np.ndarray) -> np.ndarray:
        """(static sigma, L, temporal sigma) of path-loss residuals ``resid`` (rows, m): one
        row per column of ``resid`` (m draws at once), NaN where L is not measurable."""
        mean = self._mean @ resid  # (links, m)
        within = ((resid - mean[self.inv]) ** 2).sum(axis=0)
        temporal_var = within / (self.count - 1).sum() if self.repeated else 0.0 * within
        r = mean - mean.mean(axis=0)
        var = np.maximum((r**2).mean(axis=0) - temporal_var * np.mean(1.0 / self.count), 0.0)
        num = np.array([(r * (b @ r)).sum(axis=0) for b in self._bins])  # (bins, m)
        lengths = [_length(num[:, c], self._pairs, float(var[c])) for c in range(len(var))]
        return np.column_stack([np.sqrt(var), lengths, np.sqrt(temporal_var)])


def _simulate(
    s: Survey, a: np.ndarray, links: _Links, model: np.ndarray, seed: int, draws: int
) -> tuple[np.ndarray, np.ndarray]:
    """Parametric bootstrap: ``draws`` surveys at this survey's own links, drawn from
    the fitted model's residual (a static field of the fitted sigma and L, the world's
    :class:`~worldserver.field.ShadowField`, plus the temporal part per sample) and fitted
    again. Returns the path-loss coefficients' deviations (draws, k) and the fitted
    (static sigma, L, temporal sigma) of each draw (draws, 3; NaN where L is not
    measurable). The least squares are linear, so a draw's coefficients less the fitted
    ones are ``pinv(A) e`` for its residual ``e``, whatever the fitted coefficients.

    The products are einsums, not BLAS: OpenBLAS's threads spin on a loaded machine and made
    a (3 x 77k) by (77k x 20) product take 1.9 s instead of 5 ms here."""
    from worldserver.field import STATIC_CLIP_SIGMAS, ShadowField, clipped

    sigma, length, temporal_sd = (float(v) for v in model)
    pinv = np.linalg.pinv(a)
    pts, p_of = np.unique(links.uniq[:, 0:2], axis=0, return_inverse=True)
    aps, a_of = np.unique(links.uniq[:, 2:4], axis=0, return_inverse=True)
    p_of, a_of = p_of.ravel(), a_of.ravel()
    dist = np.hypot(*(links.uniq[:, 0:2] - links.uniq[:, 2:4]).T)
    block = max(1, _SIM_BLOCK // len(aps))
    rng = np.random.default_rng([seed, 1])

    def static(r: int) -> np.ndarray:
        """One draw of the static field at every link, in dB."""
        if sigma <= 0:
            return np.zeros(len(dist))
        if math.isnan(length):  # no measurable correlation: an uncorrelated static part
            z = rng.standard_normal(len(dist))
            return sigma * np.clip(z, -STATIC_CLIP_SIGMAS, STATIC_CLIP_SIGMAS)
        field = ShadowField(length, [seed, 2, r])
        p1, p2 = field.features(pts)
        q1, q2 = field.features(aps)
        g = np.empty(len(dist))
        for lo in range(0, len(pts), block):  # S(p, q) of a block of points and all APs
            at = np.flatnonzero((p_of >= lo) & (p_of < lo + block))
            sub = np.einsum("pm,qm->pq", p1[lo : lo + block], q2)
            sub += np.einsum("qm,pm->pq", q1, p2[lo : lo + block])
            g[at] = sub[p_of[at] - lo, a_of[at]]
        return clipped(g / field.norm(dist), sigma)

    coefs, stats = [], []
    for lo in range(0, draws, _SIM_CHUNK):  # draws in chunks: bounded memory
        chunk = range(lo, min(lo + _SIM_CHUNK, draws))
        e = np.column_stack([static(r)[links.inv] for r in chunk])
        e += rng.normal(0.0, temporal_sd, e.shape)
        c = np.einsum("kr,rm->km", pinv, e)
        coefs.append(c.T)
        stats.append(links.stats(e - np.einsum("rk,km->rm", a, c)))
    return np.concatenate(coefs), np.concatenate(stats)


def fit_survey(s: Survey, walls: np.ndarray | None, seed: int = 0, draws: int = BOOTSTRAP) -> Fit:
    """Every figure of the model from one survey (see the module docstring); ``draws``
    simulated surveys give the errors."""
    a, coef, cov_err, resid = _fit_path_loss(s, walls)
    links = _Links(s)
    model = links.stats(resid[:, None])[0]
    sigma, length, temporal_sd = (float(v) for v in model)
    coefs, boot = _simulate(s, a, links, model, seed, draws)
    err = np.maximum(cov_err, np.std(coefs, axis=0))
    wall = (float(coef[2]), float(err[2])) if a.shape[1] == 3 else None
    return Fit(
        p0_dbm=(float(coef[0]), float(err[0])),
        exponent=(float(coef[1]), float(err[1])),
        wall_db=wall,
        static_sigma_db=(sigma, float(np.nanstd(boot[:, 0]))),
        decorrelation_m=None if math.isnan(length) else (length, float(np.nanstd(boot[:, 1]))),
        temporal_sigma_db=(temporal_sd, float(np.std(boot[:, 2]))) if links.repeated else None,
        rows=len(s),
        links=len(links.uniq),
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


def _length(num: np.ndarray, pairs: np.ndarray, var: float) -> float:
    """L of exp(-d / L) fitted to the residuals' correlation against receiver separation:
    ``num`` the sum of r_i r_j per 1 m bin of separation, ``pairs`` the pairs in each; NaN
    when it cannot be measured."""
    use = pairs >= 10
    if var <= 0 or use.sum() < 3:
        return math.nan
    centre = (np.arange(len(pairs)) + 0.5) * BIN_M
    rho = num[use] / pairs[use] / var
    from scipy.optimize import curve_fit

    try:
        (length,), _ = curve_fit(
            lambda d, length: np.exp(-d / length),
            centre[use],
            rho,
            p0=(4.0,),
            sigma=1.0 / np.sqrt(pairs[use]),
            bounds=(0.05, 1000.0),
        )
    except (RuntimeError, ValueError):
        return math.nan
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
