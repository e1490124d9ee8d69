"""The IMC filter F chosen on the identified model and the record's noise (a change from XT).

XT fixes F's pole per model type (a_F 0.355 for the sandwich, 0.517 for the Hammerstein
model, n = 1), tuned on its stage. On other stages that filter can be far too fast: the
sensor's noise in d_m goes through F into G_c, and where the inverse drops zeros of L̂1
(:func:`~piezolab.control.imc.approximate_inverse`) Ĥ⁻¹ then follows a jittery path that
Ĥ — the model's and the stage's, behind L̂1 — never sees. The two hysteresis memories part
and the output drifts, with no feedback to see it (the drift is in G_c, not in d_m; in a
probe on a zoo model with a dropped L̂1 zero, 3 nm of noise in the target alone moved its
output 0.69 µm, open loop). A slower, higher-order F removes it (bench tracking
2026-12-18T15:48Z, the Duhem-type zoo member's XT reference: 1.855 µm with XT's F, 0.141 with
the one chosen here) and costs a little where nothing drifts.

:func:`tune_imc_filter` chooses (a_F, n) from :data:`GRID` by simulating the IMC on the
identified model itself as the plant — the model's own chain, plus white measurement noise
of the level :func:`measurement_noise_um` estimates from a record — on the reference to be
tracked, with the model's L̂2 gain as identified and off by ±``gain_margin`` (the stage's
true gain is only known to that; :func:`relative_error` of the model on a held-out record); the worst max |r − y| after ``skip`` samples decides,
ties to the faster filter. Nothing of the stage is read but its record.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from piezolab.control.imc import IMCController, ModelChain
from piezolab.identify.uncertainty import measurement_noise_um, relative_error  # the identification run's figures
from piezolab.models.lti import LTIModel

__all__ = ["GRID", "FilterChoice", "measurement_noise_um", "relative_error", "tune_imc_filter", "with_l2_gain"]

# (a_F, n): XT's two poles first, then slower and second-order filters.
GRID: tuple[tuple[float, int], ...] = ((0.355, 1), (0.517, 1), (0.355, 2), (0.6, 1), (0.6, 2), (0.75, 2), (0.85, 2))
GAIN_MARGIN = 0.1
HOLD_SAMPLES = 600  # at r(0) before the reference starts (the model settles there)
SKIP_SAMPLES = 300  # 10 ms at 30 kHz: scored after, as the tracking benchmarks score


@dataclass(frozen=True)
class FilterChoice:
    """The chosen ``a_f``, ``n`` and every candidate's worst max error (µm) on the model."""

    a_f: float
    n: int
    noise_um: float
    candidates: list[dict[str, Any]] = field(default_factory=list)
    gain_margin: float = GAIN_MARGIN

    def to_dict(self) -> dict[str, Any]:
        return {"a_f": self.a_f, "n": self.n, "noise_um": self.noise_um, "gain_margin": self.gain_margin,
                "candidates": self.candidates,
                "by": f"worst max error on the model with noise, L̂2 gain ×(1 ± {self.gain_margin:.3g})"}


def with_l2_gain(model, factor: float):
    """``model`` with L̂2's gain scaled by ``factor`` (the model's gain off, its dynamics kept)."""
    l2 = model.l2
    return model.with_parts(l2=LTIModel(tuple(factor * b for b in l2.b), l2.a))


def _model_loop(controller: IMCController, plant_model, reference: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The IMC against ``plant_model`` (its own chain, noise-free) measured with ``noise``; y before each u."""
    plant = ModelChain(plant_model)
    controller.reset()
    controller.hold()
    y, r0 = 0.0, float(reference[0])
    for k in range(HOLD_SAMPLES):
        y = plant.step(controller.step(y + noise[k], r0))
    controller.start_reference()
    out = np.empty(len(reference))
    for k, r in enumerate(reference):
        out[k] = y
        y = plant.step(controller.step(y + noise[HOLD_SAMPLES + k], float(r)))
    return out


def tune_imc_filter(model, reference, noise_um: float, *, grid=GRID, gain_margin: float = GAIN_MARGIN,
                    seed: int = 0, **imc_settings) -> FilterChoice:
    """(a_F, n) of :data:`GRID` with the lowest worst-case max error on the model (module docstring).

    ``model``: the sandwich (or Hammerstein) model the IMC is built on; ``reference`` (µm) the
    one it will track; ``noise_um`` the measurement noise's σ (:func:`measurement_noise_um`);
    ``imc_settings`` go to every :class:`IMCController` (form, preview, …).
    """
    reference = np.asarray(reference, dtype=np.float64)
    if reference.ndim != 1 or len(reference) <= SKIP_SAMPLES or not np.all(np.isfinite(reference)):
        raise ValueError(f"reference: a finite 1-D array longer than {SKIP_SAMPLES} samples is required")
    if not (np.isfinite(noise_um) and noise_um >= 0):
        raise ValueError(f"noise_um: must be a finite number >= 0, got {noise_um!r}")
    noise = noise_um * np.random.default_rng(seed).standard_normal(HOLD_SAMPLES + len(reference))
    plants = [model] + [with_l2_gain(model, 1.0 + s * gain_margin) for s in (-1.0, 1.0) if gain_margin > 0]
    rows, best = [], None
    for a_f, n in grid:
        worst = 0.0
        for plant in plants:
            controller = IMCController(model, a_f=a_f, n=n, reference=reference, **imc_settings)
            y = _model_loop(controller, plant, reference, noise)
            err = np.abs(reference - y)[SKIP_SAMPLES:]
            worst = max(worst, float(err.max()) if np.all(np.isfinite(err)) else np.inf)
        rows.append({"a_f": a_f, "n": n, "worst_max_err_um": worst})
        if best is None or worst < best[2]:
            best = (a_f, n, worst)
    return FilterChoice(best[0], best[1], float(noise_um), rows, float(gain_margin))
