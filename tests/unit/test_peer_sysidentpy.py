"""The SysIdentPy NARX peer harness (benchmarks/peers/sysidentpy_narx.py).

The first run builds the peer venv ``.venv-peers/sysidentpy`` from PyPI (about half a
minute); later runs reuse it. The peer must identify a small polynomial NARX system that
is in its own model class: this checks the harness (data in, free run, figures out), not
piezolab's models.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from benchmarks.peers import sysidentpy_narx as peer

ROOT = Path(__file__).resolve().parents[2] / ".venv-peers"
NOISE = 0.002


def narx_record(n: int, seed: int, noise: float = NOISE) -> tuple[np.ndarray, np.ndarray]:
    """y(k) = 0.5 y(k−1) + 0.3 u(k−1) + 0.1 u(k−1)² + e(k), u held random levels in [−1, 1]."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1.0, 1.0, n), rng.integers(1, 6, n))[:n]
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.5 * y[k - 1] + 0.3 * u[k - 1] + 0.1 * u[k - 1] ** 2
    return u, y + noise * rng.standard_normal(n)


SMALL_GRID = {
    "degrees": [1, 2],
    "ylags": [1, 2],
    "xlags": [1, 2],
    "sizes": ["aic", "bic", 2, 3, 4],
    "refine_top": 2,
    "refine_variants": [{"estimator": "rls:0.999"}, {"decimate": 2}],
    "scale": "none",  # so that the terms' parameters read in the system's own units
}


@pytest.fixture(scope="module")
def peer_python() -> Path:
    return peer.ensure_peer_venv(ROOT)


@pytest.fixture(scope="module")
def result(peer_python) -> dict:
    records = {
        "sweep": narx_record(1500, seed=1),
        "validation": narx_record(1000, seed=2),
        "validation_nopulse": narx_record(1000, seed=3),
    }
    return peer.run_peer(records, fs=1000.0, settings=SMALL_GRID, timeout_s=300, root=ROOT)


def test_venv_is_reused(peer_python):
    stamp = peer_python.parent.parent / peer.STAMP_NAME
    before = stamp.stat().st_mtime_ns
    assert peer.ensure_peer_venv(ROOT) == peer_python
    assert stamp.stat().st_mtime_ns == before
    assert stamp.read_text().strip() == peer.requirements_hash()


def test_peer_venv_has_sysidentpy_and_not_piezolab(peer_python):
    found = subprocess.run([str(peer_python), "-I", "-c", "import sysidentpy, numpy; print(numpy.__version__)"],
                           capture_output=True, text=True)
    assert found.returncode == 0, found.stderr
    assert found.stdout.strip() == "2.3.5"
    assert subprocess.run([str(peer_python), "-I", "-c", "import piezolab"], capture_output=True).returncode != 0


def test_peer_identifies_a_narx_system(result):
    assert result["diverged"] is False
    assert result["settings"]["degree"] == 2
    # free run on unseen inputs: errors of the order of the measurement noise
    assert result["rms_err_um"] < 3 * NOISE
    assert result["max_err_um"] < 15 * NOISE
    assert result["max_err_nopulse_um"] < 15 * NOISE
    assert result["fit_pct"] > 98.0
    params = dict(result["terms"])
    assert params["y(k-1)"] == pytest.approx(0.5, abs=0.01)
    assert params["x1(k-1)"] == pytest.approx(0.3, abs=0.01)
    assert params["x1(k-1)^2"] == pytest.approx(0.1, abs=0.01)
    assert result["fit_seconds"] >= 0


def test_result_reports_every_tried_setting(result):
    tried = result["tried"]
    assert len(tried) == result["n_tried"] > 2 * 2 * 2 * 4
    for entry in tried:
        assert {"degree", "ylag", "xlag", "size", "estimator", "scale", "decimate", "diverged"} <= set(entry)
    assert any(e["estimator"] == "rls:0.999" for e in tried)
    assert any(e["decimate"] == 2 for e in tried)
    chosen = result["settings"]
    best = min(e["holdout_rms_um"] for e in tried if not e["diverged"])
    assert chosen["holdout_rms_um"] == best
    json.dumps(result, allow_nan=False)  # nulls, never NaN or Infinity


def test_figures_and_divergence_helpers():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    figures = peer.free_run_figures(y, y + 0.5)
    assert figures["max_err"] == pytest.approx(0.5)
    assert figures["rms_err"] == pytest.approx(0.5)
    assert figures["fit_pct"] == pytest.approx(100 * (1 - 1.0 / np.sqrt(5.0)))
    blown = peer.free_run_figures(y, np.array([0.0, 1.0, np.inf, np.nan]))
    assert blown == {"max_err": None, "rms_err": None, "fit_pct": None, "diverged": True}
    assert peer.exploded(np.array([0.0, 1e6]), y, 10.0)
    assert not peer.exploded(y + 1.0, y, 10.0)
    assert peer.json_safe({"a": [np.float64("inf"), np.int64(3)], "b": np.nan}) == {"a": [None, 3], "b": None}


def test_unknown_settings_and_missing_records_are_refused():
    with pytest.raises(ValueError, match="unknown peer settings"):
        peer.merged_settings({"degree": 2})
    with pytest.raises(ValueError, match="missing"):
        peer.run_peer({"sweep": (np.zeros(10), np.zeros(10))}, fs=1.0)
