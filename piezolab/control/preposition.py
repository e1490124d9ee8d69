"""Pre-positioning before a tracking run (PLANT.md, "Pre-positioning").

A run with an initial offset first brings each axis to ``r(0) − offset`` and holds it
there until it has stayed within ±``band_um`` (10 nm) for ``hold_samples`` (1 ms at
30 kHz); only then does the reference start at k = 0. The pre-positioning samples are
recorded but not scored.

The same :class:`PrePositioner` runs inside the stage's executor (co-located placement)
and in the control service (remote placement), so both give the same trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PrePositioner:
    """Per-sample state machine: which reference value to use, and when the run proper starts.

    ``targets``: per loop axis, the pre-positioning set-point r(0) − offset (µm).
    ``step(measured)`` is called once per sample with the loop axes' y(k); it returns
    True while pre-positioning goes on (use :attr:`targets` as the reference) and False
    from the first sample of the run proper (use r(k − :attr:`length`)).
    """

    targets: list[float]
    band_um: float = 0.01
    hold_samples: int = 30
    max_samples: int = 15_000
    length: int = field(default=0, init=False)
    done: bool = field(default=False, init=False)
    _inside: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if self.band_um <= 0:
            raise ValueError(f"band_um: must be positive, got {self.band_um}")
        if self.hold_samples < 1:
            raise ValueError(f"hold_samples: must be at least 1, got {self.hold_samples}")
        if not self.targets:
            self.done = True

    def step(self, measured: list[float]) -> bool:
        if self.done:
            return False
        inside = all(abs(y - target) <= self.band_um for y, target in zip(measured, self.targets))
        self._inside = self._inside + 1 if inside else 0
        if self._inside > self.hold_samples:
            # Held for hold_samples already: this sample is the run's k = 0.
            self.done = True
            return False
        if self.length >= self.max_samples:
            raise TimeoutError(f"pre-positioning: not settled within ±{self.band_um * 1000:g} nm for "
                               f"{self.hold_samples} samples after {self.max_samples} samples")
        self.length += 1
        return True
