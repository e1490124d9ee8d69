"""``StageDriver``: what a stage's hardware (or simulation) must offer the stage service.

A real DAQ driver implements this protocol; :class:`SimulatedStageDriver` wraps the
reference plants of PLANT.md and is the first implementation. The service never talks
to hardware except through these four calls, and only after :mod:`services.stage.safety`
has clamped and checked every command.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from piezolab.plants import make_plant


@dataclass(frozen=True)
class DriverInfo:
    """Static description of a stage's hardware."""

    name: str
    simulated: bool
    sample_rate: float
    axes: tuple[str, ...]
    input_range: tuple[float, float]
    output_range: tuple[float, float]
    sensor_range: tuple[float, float]
    internal_signals: tuple[str, ...] = ()


@runtime_checkable
class StageDriver(Protocol):
    """The hardware side of a stage, sample-synchronous.

    Timing (the same for every driver): ``measure()`` returns y(k), the output at the
    current instant; ``apply(u)`` applies the rows u(k), u(k+1), … in turn and returns,
    per row, the columns recorded at that instant (``<axis>.applied``,
    ``<axis>.measured`` and, for simulations, the true internal signals).
    """

    info: DriverInfo

    def measure(self) -> np.ndarray:
        """y(k) per axis, µm, without advancing time."""

    def apply(self, commands: np.ndarray) -> dict[str, np.ndarray]:
        """Apply an (n, n_axes) block of already-checked commands; return the recorded columns."""

    def reset(self) -> None:
        """Return to rest (simulation: the plant's rest state and seed; hardware: no-op)."""


class SimulatedStageDriver:
    """A :class:`StageDriver` running one of the reference plants (PLANT.md)."""

    def __init__(self, plant: str = "xt-stage", seed: int = 0, **options: float) -> None:
        self.plant = make_plant(plant, seed=seed, **options)
        self.info = DriverInfo(
            name=plant,
            simulated=True,
            sample_rate=float(self.plant.fs),
            axes=tuple(self.plant.axes),
            input_range=tuple(self.plant.input_range),
            output_range=tuple(self.plant.output_range),
            sensor_range=tuple(self.plant.sensor_range),
            internal_signals=tuple(self.plant.internal_signals),
        )
        # Compile (or load from cache) the plant's kernels now, not inside the first request.
        self.plant.run(np.zeros((2, len(self.info.axes))))
        self.plant.reset()

    @property
    def compiled_plant(self):
        """The plant, for the executor's compiled co-located loop (which steps its kernel in place).

        Real drivers have no such attribute: their loops are stepped from Python.
        """
        return self.plant

    def measure(self) -> np.ndarray:
        return self.plant.measure()

    def apply(self, commands: np.ndarray) -> dict[str, np.ndarray]:
        return self.plant.run(commands).columns

    def reset(self) -> None:
        self.plant.reset()
