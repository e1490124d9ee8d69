"""Simulated plants selectable by name: the reference plants of PLANT.md and the zoo.

    plant = make_plant("xt-stage", seed=0)          # or "cc-actuator"
    y = plant.measure()                              # y_m(k), µm per axis
    record = plant.run(u)                            # u: (n, n_axes) V
    record.columns["x.measured"], record.saturated

The zoo (:mod:`piezolab.plants.zoo`: two-axis piezo stages of other forms,
:func:`zoo_members`; :mod:`piezolab.plants.cc_zoo`: LuGre actuators, :func:`cc_zoo_members`)
is selectable the same way; every member's class has ``describe()``.

Add new plants beside these (a module and an entry in :data:`PLANTS`); never change the
reference ones silently.
"""

from __future__ import annotations

import time

import numpy as np

from .base import Plant, PlantRecord, adc, adc_code, clamp_input, dac_code, quantise_dac, safe_state_ramp
from .cc_actuator import CCActuator
from .cc_zoo import CC_ZOO_PLANTS, cc_zoo_members
from .xt_stage import XTStage, rate_independent_bouc_wen
from .zoo import ZOO_PLANTS, ZooPlant, noise_floor_um, zoo_members

PLANTS: dict[str, type[Plant]] = {XTStage.name: XTStage, CCActuator.name: CCActuator, **ZOO_PLANTS, **CC_ZOO_PLANTS}


def make_plant(name: str, seed: int = 0, **options) -> Plant:
    """A fresh plant ``name`` at rest with noise seed ``seed``; ``options`` go to its constructor."""
    try:
        cls = PLANTS[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; known plants: {', '.join(sorted(PLANTS))}") from None
    return cls(seed=seed, **options)


def benchmark_waveform(n_samples: int, n_axes: int, fs: float = 30000.0) -> np.ndarray:
    """A deterministic 0.5–9.5 V two-tone command (minor loops all along) for timing runs."""
    t = np.arange(n_samples) / fs
    phases = np.arange(n_axes) * 0.7
    return 5.0 + 3.5 * np.sin(2 * np.pi * 7.0 * t[:, None] + phases) + 1.0 * np.sin(
        2 * np.pi * 613.0 * t[:, None] + 2 * phases
    )


def plant_throughput(name: str = "xt-stage", n_samples: int = 3_000_000, seed: int = 0) -> float:
    """Samples per second of ``run()`` on one ``n_samples`` waveform (all axes at once).

    JIT warm-up excluded; best of 3 runs, each from rest.
    """
    plant = make_plant(name, seed=seed)
    u = benchmark_waveform(n_samples, len(plant.axes), plant.fs)
    plant.run(u[:1000])
    best = float("inf")
    for _ in range(3):
        plant.reset()
        start = time.perf_counter()
        record = plant.run(u)
        best = min(best, time.perf_counter() - start)
        del record
    return n_samples / best


__all__ = [
    "PLANTS",
    "CCActuator",
    "Plant",
    "PlantRecord",
    "XTStage",
    "ZooPlant",
    "adc",
    "adc_code",
    "benchmark_waveform",
    "cc_zoo_members",
    "clamp_input",
    "dac_code",
    "make_plant",
    "noise_floor_um",
    "plant_throughput",
    "quantise_dac",
    "rate_independent_bouc_wen",
    "safe_state_ramp",
    "zoo_members",
]
