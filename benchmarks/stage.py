"""``piezolab bench stage``: plant speed, PLANT.md's triangle check, playback over the bus.

Fields (a contract other tools read): ``plant_samples_per_s`` (the xt-stage plant alone,
both axes, a sample counted once for both), ``playback_samples_per_s`` (a 300 000-sample
two-axis waveform through a ``piezolab stage`` process over Zenoh, request to last
frame), ``triangle_peak_um_x`` and ``loop_width_pct_x`` (0 → 10 → 0 V, 1 s each way).
Targets (issue 2): ≥ 3 000 000 and ≥ 1 000 000 samples/s.
"""

from __future__ import annotations

import time

import numpy as np

from piezolab.plants import make_plant, plant_throughput
from services.bus.config import open_session
from services.stage.client import StageClient, list_stages
from stack.launch import free_port, stage_process
from stack.settings import Settings

PLAYBACK_SAMPLES = 300_000
TARGETS = {"plant_samples_per_s": 3_000_000, "playback_samples_per_s": 1_000_000}


def triangle_check(plant_name: str = "xt-stage", axis: str = "x", seconds_each_way: float = 1.0) -> tuple[float, float]:
    """Peak (µm) and loop width (largest vertical gap between branches, % of peak) of a 0→10→0 V triangle from rest."""
    plant = make_plant(plant_name)
    n = int(round(seconds_each_way * plant.fs))
    rising = np.linspace(0.0, 10.0, n + 1)
    u = np.concatenate([rising, rising[-2::-1]])
    record = plant.run(np.column_stack([u] * len(plant.axes)))
    y = record.columns[f"{axis}.position"]
    peak = float(y.max())
    up, down = y[: n + 1], y[n:][::-1]  # both indexed by the same input value
    return peak, float(np.max(np.abs(down - up)) / peak * 100.0)


def playback_throughput(settings: Settings, repeats: int = 3) -> float:
    """Samples/s of a two-axis 300 000-sample playback through a stage process, best of ``repeats``."""
    stage_settings = settings.model_copy(update={"zenoh_port": free_port(), "zenoh_mode": "peer", "stage_id": "bench"})
    u = np.linspace(0.0, 9.0, PLAYBACK_SAMPLES)
    with stage_process(stage_settings):
        session = open_session(stage_settings, listen=False)
        try:
            deadline = time.monotonic() + 10
            while "bench" not in list_stages(session, timeout_s=0.5) and time.monotonic() < deadline:
                pass
            client = StageClient(session, "bench")
            client.playback({"x": u[:1000], "y": u[:1000]}, reset=True)  # connection warm-up
            best = float("inf")
            for _ in range(repeats):
                start = time.perf_counter()
                recording = client.playback({"x": u, "y": u}, reset=True)
                best = min(best, time.perf_counter() - start)
                if recording.summary.n_samples != PLAYBACK_SAMPLES:
                    raise RuntimeError(f"playback returned {recording.summary.n_samples} samples")
        finally:
            session.close()
    return PLAYBACK_SAMPLES / best


def run(settings: Settings) -> dict:
    peak, width = triangle_check()
    return {
        "plant_samples_per_s": round(plant_throughput("xt-stage", n_samples=3_000_000)),
        "playback_samples_per_s": round(playback_throughput(settings)),
        "triangle_peak_um_x": round(peak, 4),
        "loop_width_pct_x": round(width, 3),
        "targets": TARGETS,
    }


def table(result: dict) -> str:
    rows = [
        ("plant_samples_per_s", f"{result['plant_samples_per_s']:,}", f"≥ {TARGETS['plant_samples_per_s']:,}"),
        ("playback_samples_per_s", f"{result['playback_samples_per_s']:,}", f"≥ {TARGETS['playback_samples_per_s']:,}"),
        ("triangle_peak_um_x", f"{result['triangle_peak_um_x']:.3f}", "50.0 ± 0.1 (PLANT.md)"),
        ("loop_width_pct_x", f"{result['loop_width_pct_x']:.2f}", "≈ 10.6 (PLANT.md)"),
    ]
    width = max(len(row[0]) for row in rows)
    lines = [f"{'metric':<{width}}  {'measured':>14}  target", "-" * (width + 40)]
    lines += [f"{name:<{width}}  {value:>14}  {target}" for name, value, target in rows]
    return "\n".join(lines)
