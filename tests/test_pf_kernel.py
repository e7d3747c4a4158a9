"""The compiled particle filter (``controller.pf_kernel = "numba"``) against the numpy one.

It is not bit-identical (numba's exp/log and summation order round differently), so the bars
are: from the same state and the same random draws one step agrees to 1e-9, and on the
recorded streams (tests/fixtures/streams) its bearing errors are those of the numpy filter.
The numpy kernel stays the default and does not import numba.
"""

from __future__ import annotations

import gzip
import importlib.util
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest

from agent.bearing import ParticleBearings
from agent.controller import Controller
from common import scenario as scen
from common.messages import Observation, decode
from common.radio import NominalRadio
from tests.conftest import run_on_both_transports

needs_numba = pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba is not installed (the dev extras)"
)
STREAMS = Path(__file__).parent / "fixtures" / "streams"
ROOT = Path(__file__).resolve().parents[1]
RADIO = NominalRadio(-40.0)


def _filter(kernel: str, seed: int) -> ParticleBearings:
    return ParticleBearings(128, 3.0, RADIO, 0.1, np.random.default_rng(seed), kernel)


def _copy_state(src: ParticleBearings, dst: ParticleBearings) -> None:
    dst.ids = list(src.ids)
    dst.positions = src.positions.copy()
    dst.weights = src.weights.copy()
    dst._rng.bit_generator.state = src._rng.bit_generator.state


@needs_numba
def test_one_step_agrees_with_numpy_for_the_same_draws() -> None:
    """Same state, same generator state: the same step to 1e-9, and the same draws consumed.

    Neighbours come, go and are sometimes unheard; sharp readings make rows resample (the
    test asserts they did), so every branch of the kernels runs.
    """
    rng = np.random.default_rng(11)
    ref, fast = _filter("numpy", 5), _filter("numba", 5)
    kernel = fast._kernel
    resampled = []
    fast._kernel = SimpleNamespace(
        predict_weight=kernel.predict_weight,
        resample_bearings=lambda *a: resampled.append(len(a[2])) or kernel.resample_bearings(*a),
    )
    dist = rng.uniform(1.0, 25.0, 30)
    for tick in range(120):
        present = [n for n in range(30) if rng.random() < 0.8]
        rssi = {
            n: RADIO.rssi(dist[n]) + rng.normal(0.0, 2.0) for n in present if rng.random() < 0.9
        }
        rssi = {n: float(v) for n, v in rssi.items()}
        odometry = tuple(float(v) for v in rng.normal((0.05, 0.0, 0.0), (0.02, 0.01, 0.1)))
        obs = Observation(tick, 0.1 * tick, odometry, (1.0,) * 16, 2.0, False, rssi, None)
        _copy_state(ref, fast)
        want = ref.update(obs, present)
        got = fast.update(obs, present)
        assert got.keys() == want.keys()
        for n, b in want.items():
            assert abs(math.remainder(got[n] - b, 2 * math.pi)) < 1e-9, (tick, n)
        assert fast.ids == ref.ids
        np.testing.assert_allclose(fast.positions, ref.positions, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.weights, ref.weights, rtol=1e-9, atol=1e-12)
        assert fast._rng.bit_generator.state == ref._rng.bit_generator.state
    assert sum(resampled) > 50  # rows were resampled, roughened and given ring particles


def _bearing_errors_deg(stream: dict, kernel: str) -> np.ndarray:
    sc = scen.load(stream["scenario"]).with_overrides(
        **stream["overrides"], **{"controller.bearing": "pf", "controller.pf_kernel": kernel}
    )
    ctl = Controller(sc.controller, stream["robot"], stream["seed"], sc.dt_s)
    errors = []
    for payload in stream["observations"]:
        obs = decode(payload, Observation)
        ctl.step(obs)
        truth = obs.bearing_truth or {}
        est = ctl.telemetry().bearings
        errors += [abs(math.remainder(est[n] - truth[n], 2 * math.pi)) for n in est if n in truth]
    return np.degrees(errors)


@needs_numba
@pytest.mark.parametrize("index", range(4))
def test_recorded_streams_give_the_numpy_filters_bearing_errors(index: int) -> None:
    """Replayed real observations: the same number of estimates, median and p90 error within 1°."""
    recorded = msgpack.unpackb(
        gzip.decompress((STREAMS / "controller_streams.msgpack.gz").read_bytes()),
        strict_map_key=False,
    )
    stream = recorded[index]
    ref = _bearing_errors_deg(stream, "numpy")
    fast = _bearing_errors_deg(stream, "numba")
    assert len(ref) > 1000 and len(fast) == len(ref)
    for q in (50, 90):
        assert abs(np.percentile(fast, q) - np.percentile(ref, q)) < 1.0, q


def test_pf_kernel_is_validated() -> None:
    with pytest.raises(scen.ScenarioError, match=r"controller\.pf_kernel"):
        scen.load("office").with_overrides(**{"controller.pf_kernel": "fortran"})
    assert scen.load("office").controller.pf_kernel == "numpy"


def test_numba_without_numba_installed_is_a_scenario_error(monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "numba" else real(name, *a)
    )
    with pytest.raises(scen.ScenarioError, match=r"controller\.pf_kernel: .*pip install"):
        scen.load("office").with_overrides(**{"controller.pf_kernel": "numba"})


@pytest.mark.e2e
def test_the_numpy_kernel_does_not_import_numba() -> None:
    code = (
        "import sys; from agent.controller import Controller; from common import scenario as s;"
        "sc = s.load('office'); Controller(sc.controller, 1, 1, sc.dt_s);"
        "assert 'numba' not in sys.modules, 'numba imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=120)


@needs_numba
@pytest.mark.e2e
def test_a_numba_run_is_the_same_over_zenoh_and_in_process(tmp_path: Path) -> None:
    """Over zenoh (agents forked by the spawner, which loaded the kernels) as in process."""
    scenario = tmp_path / "numba.toml"
    scenario.write_text('base = "office"\nrobots = 5\n[controller]\npf_kernel = "numba"\n')
    runs = run_on_both_transports(tmp_path, "--scenario", str(scenario), "--max-time", "40")
    assert runs["zenoh"]["robots_final"] == runs["inproc"]["robots_final"]
    assert runs["zenoh"]["coverage_series"] == runs["inproc"]["coverage_series"]
    assert any(abs(r["x"]) + abs(r["y"]) > 0 for r in runs["inproc"]["robots_final"])
    assert runs["zenoh"]["pf_kernel"] == runs["inproc"]["pf_kernel"] == "numba"  # told apart
