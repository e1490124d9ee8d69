"""``piezolab bench ident``: every identification method on the same records, scored alike.

On ``xt-stage`` X (seed 0): step 1 on the degenerated record, step 2 on the paper's
4000-sample sweep u2 (plus the project's pulse sweep, see below), validation on the
5000-sample u_v with its ±10 V pulses and on the same u_v without them. Each record is
played from rest through its own fresh plant (seeds 0, 1, 2, … in the order of
``RECORDS``), and models see the applied (clamped, quantised) command.

The project's procedure adds two records the paper does not have, and the JSON names
them: ``pulse_sweep`` (the paper's sweep with ±10 V pulses: the paper's sweep alone
never moves ŵ1 the way the validation pulses do) for identification, and ``heldout`` (a
different chirp with pulses) for choosing the hysteresis family. Every model is fitted
on the same identification records.

JSON (a contract): ``{"models": {name: {"max_err_um", "rms_err_um", "fit_pct",
"max_err_nopulse_um", "fit_seconds"}}, "records": {...}, "targets": {...}, ...}``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from piezolab.datasets import Dataset, make_dataset
from piezolab.identify.step2 import identification_signals
from piezolab.metrics import validation_metrics
from piezolab.models import model_from_json
from piezolab.plants import make_plant
from piezolab.signals import design
from stack.settings import Settings

FS = 30000.0
RECORDS = ("degenerated", "swept_sine", "pulse_sweep", "heldout", "validation", "validation_nopulse")
TARGETS = {"sandwich.max_err_um": 0.03, "sandwich.max_err_nopulse_um": 0.015, "baseline_ratio": 20.0,
           "sandwich.fit_seconds": 5.0}


def make_records(seed: int = 0, axis: str = "x") -> dict[str, Dataset]:
    """The benchmark's records, each from rest through a fresh ``xt-stage``, played on ``axis``."""
    commands = identification_signals(FS)
    commands["validation"] = design("xt_validation", {}, FS).samples
    commands["validation_nopulse"] = design("xt_validation", {"n_pulses": 0}, FS).samples
    records = {}
    for offset, name in enumerate(RECORDS):
        plant = make_plant("xt-stage", seed=seed + offset)
        u = np.asarray(commands[name], dtype=np.float64)
        played = [u if name_ == axis else np.zeros_like(u) for name_ in plant.axes]
        columns = plant.run(np.column_stack(played)).columns
        records[name] = make_dataset(columns[f"{axis}.applied"], columns[f"{axis}.measured"], FS, name=name,
                                     source="stage", meta={"plant": "xt-stage", "axis": axis, "seed": seed + offset})
    return records


def _score(model: Any, records: dict[str, Dataset], fit_seconds: float) -> dict[str, float]:
    with_pulses = validation_metrics(records["validation"].y, model.simulate(records["validation"].u))
    without = validation_metrics(records["validation_nopulse"].y, model.simulate(records["validation_nopulse"].u))
    return {"max_err_um": with_pulses.max_err_um, "rms_err_um": with_pulses.rms_err_um, "fit_pct": with_pulses.fit_pct,
            "max_err_nopulse_um": without.max_err_um, "fit_seconds": fit_seconds}


def run(settings: Settings) -> dict:
    from piezolab.identify.procedure import identify

    records = make_records(seed=settings.seed)
    models: dict[str, dict] = {}
    start = time.perf_counter()
    result = identify("sandwich", degenerate=records["degenerated"], sweep=records["swept_sine"],
                      heldout=records["heldout"], extra=[records["pulse_sweep"]], options={"family": "auto"})
    models["sandwich"] = _score(result.model, records, time.perf_counter() - start)
    models["sandwich"]["family"] = result.report["family"]
    for family, entry in result.report["families"].items():
        models[f"sandwich_{family}"] = {**_score(model_from_json(entry["model"]), records, entry["fit_seconds"]),
                                        "heldout_max_err_um": entry["heldout_max_err_um"]}
    # Every baseline at its best on the same records: the Hammerstein model with L1 = 1 (the
    # paper's) and with L1 = the identified delay; the PI model the procedure chose on the
    # held-out record (``pi``: candidates in ``pi_selection``) and the paper's setting beside it.
    for name, method, options in (("hammerstein", "hammerstein", None), ("hammerstein_delay", "hammerstein_delay", None),
                                  ("pi", "pi", None), ("pi_paper", "pi", {"method": "rls", "n_operators": 200}),
                                  ("arx", "arx", None)):
        start = time.perf_counter()
        fitted = identify(method, degenerate=records["degenerated"], sweep=records["swept_sine"],
                          heldout=records["heldout"], extra=[records["pulse_sweep"]], options=options)
        models[name] = _score(fitted.model, records, time.perf_counter() - start)
        if name == "pi":
            models[name]["selected"] = fitted.report.get("selected")
            pi_selection = fitted.report.get("candidates")
    models["sysidentpy_narx"] = _peer(records)
    best = models["sandwich"]["max_err_um"]
    baselines = ("hammerstein", "hammerstein_delay", "pi", "pi_paper", "arx", "sysidentpy_narx")
    ratios = {name: (models[name]["max_err_um"] or float("inf")) / best for name in baselines}
    return {
        "models": models,
        "baseline_ratios": ratios,
        "pi_selection": pi_selection,
        "records": {name: {"samples": d.n_samples, "seed": d.meta["seed"]} for name, d in records.items()},
        "identification_records": ["degenerated", "swept_sine", "pulse_sweep"],
        "selection_record": "heldout",
        "targets": TARGETS,
    }


def _peer(records: dict[str, Dataset]) -> dict:
    from benchmarks.peers.sysidentpy_narx import ensure_peer_venv, run_peer

    ensure_peer_venv()
    sweep_u = np.concatenate([records["swept_sine"].u, records["pulse_sweep"].u])
    sweep_y = np.concatenate([records["swept_sine"].y, records["pulse_sweep"].y])
    result = run_peer({"sweep": (sweep_u, sweep_y), "validation": (records["validation"].u, records["validation"].y),
                       "validation_nopulse": (records["validation_nopulse"].u, records["validation_nopulse"].y)}, fs=FS)
    # Every tried setting (hundreds) would swamp the JSON: keep the count, drop the list.
    result["n_tried"] = len(result.pop("tried", [])) or result.get("n_tried")
    return result


def table(result: dict) -> str:
    lines = [f"{'model':<18} {'max err µm':>11} {'rms µm':>9} {'fit %':>8} {'max no-pulse':>13} {'fit s':>7}"]
    lines.append("-" * len(lines[0]))
    for name, m in result["models"].items():
        fmt = lambda v, spec: "—" if v is None else format(v, spec)  # noqa: E731
        lines.append(f"{name:<18} {fmt(m.get('max_err_um'), '11.4f')} {fmt(m.get('rms_err_um'), '9.4f')} "
                     f"{fmt(m.get('fit_pct'), '8.3f')} {fmt(m.get('max_err_nopulse_um'), '13.4f')} "
                     f"{fmt(m.get('fit_seconds'), '7.2f')}")
    lines.append(f"selected family: {result['models']['sandwich'].get('family')}; "
                 f"targets: sandwich max ≤ {TARGETS['sandwich.max_err_um']} µm, no-pulse ≤ "
                 f"{TARGETS['sandwich.max_err_nopulse_um']} µm, baselines ≥ {TARGETS['baseline_ratio']}×, "
                 f"fit ≤ {TARGETS['sandwich.fit_seconds']} s")
    return "\n".join(lines)
