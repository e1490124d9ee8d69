"""The run a panel's launch button queues, as the ``POST /api/runs`` body (docs/rest.md "Runs").

Kept simple on purpose, and said so in the panel:

- an **excitation** (a signal in volts) queues an identification run on axis ``x`` with the
  designed signal in the slot its type belongs to (the degenerated signal is step 1's
  record, the validation input the validation record, any other excitation the sweep);
  the other records take the paper's defaults;
- a **reference** (a signal in µm) queues a co-located tracking run on axis ``x``: the
  sandwich IMC with the newest sandwich model an identification run on that stage produced.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

# Which identification record a designed excitation stands for.
IDENTIFICATION_SLOTS = {"degenerated": "degenerate", "xt_validation": "validation"}
DEFAULT_SLOT = "sweep"
AXIS = "x"
TRACKING_CONTROLLER = {"type": "imc"}  # the paper's sandwich IMC with its default filter and preview


class LaunchRefused(Exception):
    """The panel cannot build a run from what is designed (e.g. no model to track with yet)."""


def identification_slot(signal_type: str) -> str:
    return IDENTIFICATION_SLOTS.get(signal_type, DEFAULT_SLOT)


def newest_sandwich_model(runs: Iterable[Mapping[str, Any]], axis: str = AXIS) -> str | None:
    """The first sandwich model id on ``axis`` among ``runs`` (public run dicts, newest first as
    ``RunManager.list`` gives them; the caller filters to succeeded identification runs on its stage)."""
    for run in runs:
        model = ((run.get("models") or {}).get(axis) or {}).get("sandwich")
        if model:
            return model
    return None


def launch_spec(signal_type: str, quantity: str, params: Mapping[str, Any], stage: str, *,
                sandwich_model: str | None = None) -> dict:
    """The run spec for the designed signal; raises :class:`LaunchRefused` when a tracking run has no model."""
    signal = {"type": signal_type, "params": dict(params)}
    if quantity == "reference":
        model = sandwich_model
        if model is None:
            raise LaunchRefused(
                f"no sandwich model identified on stage {stage!r} yet: launch an identification run "
                "(design an excitation) first, then track this reference with its model")
        controller = {**TRACKING_CONTROLLER, "model": model}
        return {"kind": "tracking", "stage": stage, "placement": "colocated",
                "axes": {AXIS: {"controller": controller, "reference": signal}}}
    return {"kind": "identification", "stage": stage,
            "axes": {AXIS: {"signals": {identification_slot(signal_type): signal}}}}


def describe_launch(signal_type: str, quantity: str) -> str:
    """One sentence for the panel: what pressing launch queues for this signal."""
    if quantity == "reference":
        return (f"**Launch** queues a *tracking* run on axis {AXIS}: this reference, tracked by the "
                "sandwich IMC with the newest sandwich model identified on the chosen stage (co-located).")
    slot = identification_slot(signal_type)
    return (f"**Launch** queues an *identification* run on axis {AXIS} with this signal as its "
            f"`{slot}` record; the other records are the paper's signals; all four methods are identified.")
