"""`relayswarm radio fit` recovers a channel it is shown; `radio show` draws one; bad input."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from common import scenario as scen
from common.scenario import RadioConfig
from relayswarm.radiotools import fit_survey, read_survey, walls_crossed
from tests.conftest import relayswarm
from worldserver.maps import load_map
from worldserver.radio import Channel


def write_survey(
    path: Path, radio: RadioConfig, seed: int, samples: int = 2, n_aps: int = 80
) -> None:
    """A survey of the office drawn from the world's own channel, on a 2.5 m grid of points.

    ``n_aps`` transmitter positions spread over the floor (a beacon carried around, as a
    survey does). With few of them, the field around each one biases P(1 m) and n together
    (10 APs: n scatters by about 0.25 between buildings), and the fit says so in its error.
    """
    m = load_map("office")
    ch = Channel(radio, list(m.solids), [seed, 3, 0])
    rng = np.random.default_rng(seed)
    aps = np.column_stack([rng.uniform(1, 99, n_aps), rng.uniform(1, 29, n_aps)])
    xs, ys = np.meshgrid(np.arange(1.25, 100, 2.5), np.arange(1.25, 30, 2.5))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    lines = ["x,y,ap_x,ap_y,rssi_dbm,ap,sample"]
    for k, ap in enumerate(aps):
        mean = ch.mean_dbm(np.repeat(ap[None], len(pts), 0), pts)
        for s in range(samples):
            rssi = mean + rng.normal(0.0, radio.shadowing_sigma_db, len(pts))
            lines += [
                f"{p[0]:.3f},{p[1]:.3f},{ap[0]:.3f},{ap[1]:.3f},{r:.3f},AP{k},{s}"
                for p, r in zip(pts, rssi, strict=True)
            ]
    path.write_text("\n".join(lines) + "\n")


MEASURED = scen.with_radio(scen.load("office"), "measured-office").radio
# a longer L: 80 APs on the office are about L apart and share the field
L6 = MEASURED.model_copy(
    update={"path_loss_exponent": 2.8, "static_sigma_db": 4.0, "decorrelation_m": 6.0}
)


@pytest.mark.parametrize(
    "radio",
    [MEASURED, L6],
    ids=["measured-office", "n2.8-sigma4-L6"],
)
def test_fit_recovers_the_channel_it_was_drawn_from(tmp_path: Path, radio: RadioConfig) -> None:
    f = tmp_path / "survey.csv"
    write_survey(f, radio, seed=11)
    s = read_survey(f)
    assert not s.bad
    fit = fit_survey(s, walls_crossed(s.point, s.ap, "office"))
    if radio.decorrelation_m <= 4.0:  # the bar, for the measured floor's 4 m
        assert fit.exponent[0] == pytest.approx(radio.path_loss_exponent, abs=0.1)
    # a longer L means fewer independent samples per survey: the bar is the fit's own error
    assert abs(fit.exponent[0] - radio.path_loss_exponent) < 3 * fit.exponent[1]
    assert fit.static_sigma_db[0] == pytest.approx(radio.static_sigma_db, rel=0.1)
    assert fit.decorrelation_m is not None
    assert fit.decorrelation_m[0] == pytest.approx(radio.decorrelation_m, rel=0.3)
    assert fit.temporal_sigma_db is not None
    assert fit.temporal_sigma_db[0] == pytest.approx(radio.shadowing_sigma_db, rel=0.1)
    assert fit.wall_db is not None
    assert fit.wall_db[0] == pytest.approx(radio.wall_attenuation_db, abs=1.0)
    assert fit.p0_dbm[0] == pytest.approx(radio.p0_dbm, abs=2.0)
    for value, err in (fit.exponent, fit.static_sigma_db, fit.decorrelation_m, fit.p0_dbm):
        assert 0 < err < abs(value)  # an uncertainty, and a sensible one


@pytest.mark.xfail(
    strict=True,
    reason="bug: the parametric bootstrap plugs in the fitted L and does not carry L's own "
    "uncertainty; this 10-AP survey fits L = 3.03 m for a true 4, so its error of n is 0.118 "
    "where the world's scatter of n over 200 fields at this geometry is 0.157 (80 APs: 0.106 "
    "reported, 0.098 true); the ratio is 1.11 where the truth's is 1.60. The many-building "
    "check is test_reported_errors_are_honest_over_many_buildings",
)
def test_few_aps_widen_the_uncertainty_of_n(tmp_path: Path) -> None:
    """Ten APs on the floor leave n less certain than eighty: the error must say so."""
    f = tmp_path / "survey.csv"
    errs = []
    for n_aps in (10, 80):
        write_survey(f, MEASURED, seed=5, samples=1, n_aps=n_aps)
        s = read_survey(f)
        errs.append(fit_survey(s, walls_crossed(s.point, s.ap, "office")).exponent[1])
    assert errs[0] > 0.05 and errs[0] > 1.5 * errs[1]  # the covariance alone: about 0.017


CALIBRATION_SEEDS = range(100, 120)


@pytest.mark.parametrize(
    ("radio", "n_aps"),
    [(MEASURED, 20), (L6, 20), (MEASURED, 10)],
    ids=["measured-office-20aps", "n2.8-sigma4-L6-20aps", "measured-office-10aps"],
)
def test_reported_errors_are_honest_over_many_buildings(
    tmp_path: Path, radio: RadioConfig, n_aps: int
) -> None:
    """The judge of the fit's uncertainty: over 20 buildings (seeds) drawn from a known
    channel, |fit - truth| < 2 x its reported error for at least 80 % of them (95 % for an
    honest Gaussian error), and the median reported error under twice the RMS error that
    was actually made (honest, not merely wide). 40 simulated surveys per fit instead of the
    CLI's 100 keep it cheap (the errors' own scatter is then about 11 %).

    Measured at 15:45 UTC (seeds 100-119, one sample per link on the office's 2.5 m grid;
    the three cases took 107 s at load 7 on the 2-core machine, 32 s at load 5.7 at 15:56):
    share within 2 x error, median reported error, RMS error made, for the AP/point
    bootstraps this replaced (100 resamples) -> the parametric bootstrap (40 draws):
    measured-office, 20 APs: p0 1.00 1.07 -> 1.00 1.48, RMS 0.96 dB; n 1.00 0.095 -> 1.00
      0.125, RMS 0.077; sigma 0.60 0.047 -> 1.00 0.098, RMS 0.099; L 0.60 0.12 -> 0.90
      0.33, RMS 0.31 m;
    n 2.8 / sigma 4 / L 6, 20 APs: p0 0.80 0.89 -> 1.00 1.44, RMS 1.25; n 0.65 0.072 ->
      0.95 0.120, RMS 0.121; sigma 0.50 0.031 -> 0.95 0.096, RMS 0.086; L 0.40 0.15 ->
      0.80 0.57, RMS 0.70 (L's estimator is biased: -0.5 m here);
    measured-office, 10 APs: p0 1.00 1.67 -> 1.00 1.83, RMS 1.37; n 0.90 0.133 -> 1.00
      0.157, RMS 0.144; sigma 0.70 0.065 -> 0.95 0.128, RMS 0.127; L 0.50 0.16 -> 0.95
      0.39, RMS 0.47.
    """
    f = tmp_path / "survey.csv"
    truth = {
        "p0": radio.p0_dbm,
        "n": radio.path_loss_exponent,
        "sigma": radio.static_sigma_db,
        "L": radio.decorrelation_m,
    }
    got: dict[str, list[tuple[float, float]]] = {k: [] for k in truth}
    for seed in CALIBRATION_SEEDS:
        write_survey(f, radio, seed=seed, samples=1, n_aps=n_aps)
        s = read_survey(f)
        fit = fit_survey(s, walls_crossed(s.point, s.ap, "office"), draws=40)
        assert fit.decorrelation_m is not None
        got["p0"].append(fit.p0_dbm)
        got["n"].append(fit.exponent)
        got["sigma"].append(fit.static_sigma_db)
        got["L"].append(fit.decorrelation_m)
    for key, value in truth.items():
        fitted, err = np.array(got[key]).T
        miss = np.abs(fitted - value)
        within = float(np.mean(miss < 2 * err))
        rms = float(np.sqrt(np.mean(miss**2)))
        print(
            f"{key}: within 2 x err {within:.2f}, median err {np.median(err):.3f}, rms {rms:.3f}",
        )
        assert within >= 0.8, (key, within)
        assert np.median(err) < 2 * rms, (key, float(np.median(err)), rms)


@pytest.mark.e2e
def test_fit_cli_writes_a_radio_table_a_scenario_can_use(tmp_path: Path) -> None:
    f = tmp_path / "survey.csv"
    write_survey(f, MEASURED, seed=3, samples=2, n_aps=20)
    with f.open("a") as fh:  # three bad rows among good ones
        fh.write("1,2,3,4,abc\n5,6,7,8\n1,1,1,1,-50\n")
    out = tmp_path / "radio.toml"
    r = relayswarm("radio", "fit", str(f), "--map", "office", "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr
    skipped = [ln for ln in r.stderr.splitlines() if ln.startswith("skipped")]
    assert len(skipped) == 1
    n_lines = len(f.read_text().splitlines())
    assert skipped[0] == (
        f"skipped 3 bad rows: row {n_lines - 2} (rssi_dbm 'abc' is not a number), "
        f"row {n_lines - 1} (rssi_dbm missing), row {n_lines} (the point is at the access point)"
    )
    data = tomllib.loads(out.read_text())
    assert set(data["radio"]) == {
        "p0_dbm",
        "path_loss_exponent",
        "wall_attenuation_db",
        "static_sigma_db",
        "decorrelation_m",
        "shadowing_sigma_db",
    }
    sc = scen.from_dict({"map": "office", **data})
    assert sc.radio.path_loss_exponent == pytest.approx(3.45, abs=0.3)  # 20 APs: coarser
    assert "[radio]" in r.stdout and "+-" in r.stdout


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("x,y,rssi_dbm\n1,2,-50\n", "the header lacks ap_x, ap_y"),
        ("", "the header lacks x, y, ap_x, ap_y, rssi_dbm"),
        ("x,y,ap_x,ap_y,rssi_dbm\n1,2,3,4,-50\n", "1 usable rows of 1, a fit needs at least 10"),
        ("x,y,ap_x,ap_y,rssi_dbm\n" + "a,b,c,d,e\n" * 20, "0 usable rows of 20"),
    ],
)
def test_unusable_surveys_exit_2_with_one_line(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    r = relayswarm("radio", "fit", str(f), timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines


@pytest.mark.e2e
def test_missing_survey_file_exits_2(tmp_path: Path) -> None:
    r = relayswarm("radio", "fit", str(tmp_path / "none.csv"), timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.e2e
def test_show_draws_the_field_from_a_point(tmp_path: Path) -> None:
    out = tmp_path / "show.png"
    r = relayswarm(
        "radio", "show", "--map", "office", "--radio", "measured-office", "--at", "30,15",
        "--out", str(out), timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    png = out.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    for bad, needle in (("500,15", "outside the map"), ("x,1", "must be X,Y")):
        r = relayswarm("radio", "show", "--map", "office", "--at", bad, timeout=60)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.splitlines()) == 1
    r = relayswarm("radio", "show", "--map", "office", "--radio", "cave", "--at", "1,1")
    assert r.returncode == 2 and "itu-office, kind, measured-office" in r.stderr
