"""Validation errors for signals and the sample-level checks shared by every waveform.

Private helper of :mod:`piezolab.signals`; import the public names from there.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

DEFAULT_MAX_SAMPLES = 10_000_000


@dataclass(frozen=True)
class FieldError:
    """One reason a signal was rejected.

    Attributes
    ----------
    field : str
        Parameter path (``"m_A"``, ``"n_samples"``), or ``"type"``, ``"fs"``,
        ``"params"``, ``"samples"`` for what is not a parameter.
    message : str
        Human-readable reason quoting the bad value and the limit.
    limit : float or str or None
        The limit that was violated, in the field's units, when there is one.
    """

    field: str
    message: str
    limit: float | str | None = None

    def __str__(self) -> str:
        return f"{self.field}: {self.message}"


class SignalValidationError(ValueError):
    """A signal design was rejected; ``.errors`` lists every reason as a :class:`FieldError`."""

    def __init__(self, errors: Sequence[FieldError], context: str = "signal") -> None:
        self.errors: list[FieldError] = list(errors)
        self.context = context
        count = len(self.errors)
        lines = [f"invalid {context} ({count} error{'s' if count != 1 else ''}):"]
        lines += [f"  {error}" for error in self.errors]
        super().__init__("\n".join(lines))

    @property
    def fields(self) -> list[str]:
        """The fields named by the errors, in order (handy in tests and REST bodies)."""
        return [error.field for error in self.errors]


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value)


def field_errors_from_pydantic(
    error: ValidationError, known_fields: Sequence[str] = ()
) -> list[FieldError]:
    """Convert a pydantic ``ValidationError`` into :class:`FieldError` items.

    Model-level checks (e.g. ``m_A > 2·m_f``) raise errors with an empty location;
    they put the field they are about in ``ctx["field"]`` so it can be named here.
    """
    converted = []
    for item in error.errors(include_url=False):
        ctx = item.get("ctx") or {}
        location = ".".join(str(part) for part in item["loc"]) or str(ctx.get("field", "params"))
        limit = next((ctx[key] for key in ("limit", "gt", "ge", "lt", "le") if key in ctx), None)
        if limit is not None and not isinstance(limit, (int, float, str)):
            limit = str(limit)
        if item["type"] == "extra_forbidden":
            message = (
                f"unknown parameter (got {_format_value(item['input'])}); "
                f"known parameters: {', '.join(known_fields)}"
            )
            limit = ", ".join(known_fields) or None
        elif item["loc"]:
            message = f"{item['msg']} (got {_format_value(item['input'])})"
        else:
            # Model-level messages already quote the values they compare.
            message = item["msg"]
        converted.append(FieldError(location, message, limit))
    return converted


def check_fs(fs: float) -> list[FieldError]:
    """Errors for a sample rate that is not a finite positive number (Hz)."""
    try:
        value = float(fs)
    except (TypeError, ValueError):
        return [FieldError("fs", f"sample rate must be a number in Hz, got {fs!r}", "> 0")]
    if isinstance(fs, bool) or not np.isfinite(value) or value <= 0:
        return [FieldError("fs", f"sample rate fs = {fs!r} Hz must be finite and > 0", 0.0)]
    return []


# explain(side, samples, index, limit) -> FieldError naming the parameter that drives a
# range violation at samples[index] (the worst one); side is "above" or "below".
# Returning None falls back to blaming the field "samples".
RangeExplainer = Callable[[str, np.ndarray, int, float], "FieldError | None"]


def validate_samples(
    samples: np.ndarray,
    value_range: tuple[float, float] | None = None,
    fs: float = 30000.0,
    *,
    instantaneous_frequency: float | np.ndarray | None = None,
    frequency_field: str = "frequency",
    intended_saturation: np.ndarray | None = None,
    max_samples: int = DEFAULT_MAX_SAMPLES,
    unit: str = "V",
    explain: RangeExplainer | None = None,
    context: str = "waveform",
) -> tuple[str, ...]:
    """Check an arbitrary waveform before it is played; return warnings or raise.

    Parameters
    ----------
    samples : array_like, 1-D
        The waveform, one value per sample period ``1/fs``.
    value_range : (low, high), optional
        Allowed closed interval in ``unit`` (e.g. the stage's 0–10 V input range).
        None skips the range check.
    fs : float
        Sample rate in Hz; must be finite and > 0.
    instantaneous_frequency : float or array_like, optional
        The waveform's intended instantaneous frequency in Hz (scalar, or one value
        per sample). Aliasing cannot be seen in the samples themselves, so the
        Nyquist check needs the design's frequency; it is skipped when absent.
    frequency_field : str
        Field named when ``|instantaneous_frequency|`` reaches ``fs/2``.
    intended_saturation : array of int, optional
        Indices of samples allowed to leave ``value_range`` (e.g. XT's ±10 V pulses,
        erratum 8): they produce a warning with their count, not an error.
    max_samples : int
        Longest waveform accepted.
    unit : str
        Unit of the samples, used in messages.
    explain : callable, optional
        ``explain(side, samples, index, limit) -> FieldError | None`` names the parameter
        that drives a range violation (``side`` is "above" or "below", ``index`` the worst
        sample); by default, or when it returns None, the field ``"samples"`` is named.
    context : str
        What is being validated, for the exception message.

    Returns
    -------
    tuple of str
        Warnings (e.g. how many intended samples will saturate).

    Raises
    ------
    SignalValidationError
        Listing every problem found; each message quotes the bad value and the limit.
    """
    errors = check_fs(fs)
    values = np.asarray(samples, dtype=np.float64)
    if values.ndim != 1:
        errors.append(FieldError("samples", f"expected a 1-D waveform, got shape {values.shape}"))
        raise SignalValidationError(errors, context)
    if values.size > max_samples:
        errors.append(
            FieldError(
                "n_samples",
                f"{values.size} samples exceed the maximum of {max_samples} samples",
                float(max_samples),
            )
        )
    finite = np.isfinite(values)
    if not finite.all():
        first = int(np.flatnonzero(~finite)[0])
        errors.append(
            FieldError(
                "samples",
                f"{int((~finite).sum())} samples are not finite (first: sample {first} "
                f"= {values[first]}); every sample must be a finite number of {unit}",
            )
        )
    if instantaneous_frequency is not None and not check_fs(fs):
        errors += _nyquist_errors(instantaneous_frequency, float(fs), frequency_field)
    warnings: list[str] = []
    if value_range is not None:
        range_errors, warnings = _range_errors(
            values, value_range, intended_saturation, unit, explain
        )
        errors += range_errors
    if errors:
        raise SignalValidationError(errors, context)
    return tuple(warnings)


def _nyquist_errors(frequency: float | np.ndarray, fs: float, field: str) -> list[FieldError]:
    magnitude = np.abs(np.atleast_1d(np.asarray(frequency, dtype=np.float64)))
    if magnitude.size == 0:
        return []
    index = int(np.argmax(magnitude))
    peak = float(magnitude[index])
    nyquist = fs / 2.0
    if peak < nyquist:
        return []
    where = f" at sample {index}" if magnitude.size > 1 else ""
    return [
        FieldError(
            field,
            f"the instantaneous frequency reaches {peak:.6g} Hz{where}, at or above the "
            f"Nyquist frequency fs/2 = {nyquist:g} Hz (fs = {fs:g} Hz); it would alias",
            nyquist,
        )
    ]


def _range_errors(
    values: np.ndarray,
    value_range: tuple[float, float],
    intended_saturation: np.ndarray | None,
    unit: str,
    explain: RangeExplainer | None,
) -> tuple[list[FieldError], list[str]]:
    low, high = (float(bound) for bound in value_range)
    if not (np.isfinite(low) and np.isfinite(high) and low < high):
        return [FieldError("value_range", f"({low:g}, {high:g}) is not an interval low < high")], []
    allowed = np.zeros(values.size, dtype=bool)
    if intended_saturation is not None and np.size(intended_saturation):
        allowed[np.asarray(intended_saturation, dtype=np.intp)] = True
    # NaN compares False on both sides: the finiteness check reports those.
    above = (values > high) & ~allowed
    below = (values < low) & ~allowed
    errors = []
    sides = (("above", above, high, "maximum"), ("below", below, low, "minimum"))
    for side, mask, limit, word in sides:
        if not mask.any():
            continue
        candidates = np.where(mask, values, -np.inf if side == "above" else np.inf)
        index = int(np.argmax(candidates) if side == "above" else np.argmin(candidates))
        value = float(values[index])
        explained = explain(side, values, index, limit) if explain is not None else None
        errors.append(
            explained
            or FieldError(
                    "samples",
                f"sample {index} is {value:.6g} {unit}, {side} the range {word} "
                f"{limit:g} {unit} ({int(mask.sum())} samples {side})",
                limit,
            )
        )
    warnings = []
    saturating = allowed & ((values > high) | (values < low))
    if saturating.any():
        warnings.append(
            f"{int(saturating.sum())} samples (the intended pulses) leave the range "
            f"{low:g}–{high:g} {unit} and will saturate at the stage, which clamps and "
            "counts them; their indices are in DesignedSignal.intended_saturation"
        )
    return errors, warnings
