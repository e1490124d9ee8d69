"""Command safety between the bus and the driver: range clamp, saturation count, NaN fault.

Every command a stage receives passes :meth:`CommandGuard.check` before the driver sees
it, so a stage never receives a command outside its rated range, whatever a client sends.
"""

from __future__ import annotations

import numpy as np

from piezolab.plants.base import safe_state_ramp


class CommandFault(ValueError):
    """A command that must not reach the hardware (NaN or infinite)."""

    def __init__(self, axis: str, index: int, value: float) -> None:
        super().__init__(f"command {axis}[{index}] = {value!r} is not finite: axis goes to its safe state")
        self.axis, self.index, self.value = axis, index, value


class CommandGuard:
    """Clamps commands to the rated input range and counts saturated samples per axis."""

    def __init__(self, axes: tuple[str, ...], input_range: tuple[float, float]) -> None:
        self.axes = axes
        self.low, self.high = input_range
        self.saturation_counts = {axis: 0 for axis in axes}

    def check(self, commands: np.ndarray, *, count: bool = True) -> tuple[np.ndarray, dict[str, int]]:
        """Return (clamped commands, saturated samples per axis in this block); raise on NaN/inf.

        ``count=False`` leaves :attr:`saturation_counts` alone: a playback checks its whole
        waveform first but counts only the samples it actually plays (see :meth:`count`).
        """
        commands = np.asarray(commands, dtype=np.float64)
        finite = np.isfinite(commands)
        if not finite.all():
            row, column = np.argwhere(~finite)[0]
            raise CommandFault(self.axes[column], int(row), float(commands[row, column]))
        clamped = np.clip(commands, self.low, self.high)
        saturated = (clamped != commands).sum(axis=0)
        counts = {axis: int(saturated[i]) for i, axis in enumerate(self.axes)}
        if count:
            self.count(counts)
        return clamped, counts

    def count(self, counts: dict[str, int]) -> None:
        """Add saturated samples (per axis) to the running totals."""
        for axis, n in counts.items():
            self.saturation_counts[axis] += n

    def ramp_to_safe_state(self, last_applied: np.ndarray, sample_rate: float) -> np.ndarray:
        """(n, n_axes) commands from the last applied values down to 0 V at 1 V/ms (PLANT.md)."""
        ramps = [safe_state_ramp(float(value), sample_rate) for value in last_applied]
        length = max(len(ramp) for ramp in ramps)
        block = np.zeros((length, len(ramps)))
        for column, ramp in enumerate(ramps):
            block[: len(ramp), column] = ramp
        return np.clip(block, self.low, self.high)
