"""``piezolab bench tracking``: XT 5.2's tracking comparison on ``xt-stage`` (seed 0).

Models come from bench ident's procedure: :func:`benchmarks.ident.make_records` and
:func:`piezolab.identify.procedure.identify` on the X axis (the same records played on
the Y axis for the Y model). The XT reference (5000 samples; Y: ``shift`` 79) starts
from 3 µm below r(0): each axis is first pre-positioned there with its own controller
(settled within ±10 nm for 1 ms, PLANT.md), then scored from k = 0 on the measured
output (:func:`piezolab.metrics.tracking_metrics`: max and RMS |r − y| after 10 ms,
settle into ±0.1 µm).

Controllers (``controllers`` in the JSON says what each one uses):

* ``pid``: Ziegler–Nichols (classic rule) from the identified sandwich's linearisation,
  untrimmed; no preview.
* ``ff_pid``: the Hammerstein model's inverse as feedforward (XT's ref. [9] identifies a
  Hammerstein model) with the same ZN gains; the feedforward previews by the
  Hammerstein model's delay.
* ``hammerstein_imc``: IMC on the Hammerstein model, a_F = 0.517 (XT), preview = its delay.
* ``sandwich_imc``: IMC on the sandwich model, a_F = 0.355 (XT), two-DOF, preview = its
  delay (2 samples; PAPER-NOTES notes 11–12).

The Hammerstein model used is the family with an analytic Ĥ⁻¹ (Bouc–Wen or generalised
PI) with the lowest held-out error: the family ``identify`` selects by held-out error
(the network) has no usable inverse — see ``extras.hammerstein_nn_imc``.

JSON (a contract): ``{"x": {"pid": M, "ff_pid": M, "hammerstein_imc": M, "sandwich_imc": M},
"xy": {"sandwich_imc": {"x": M, "y": M}}, "compound": {...}, ...}``, M = ``{"max_err_um",
"rms_err_um", "settle_ms"}``. ``compound`` is cc-actuator's better inputs (``inputs`` names
them; ``compound_inputs`` has both rows in full) and ``cc_zoo`` is ``{plant: {"paper_inputs":
C, "best_inputs": C}}`` for cc-actuator and every cc zoo member
(:func:`compound_on_every_actuator`), C = ``{"max_err_um", "max_err_without_rbf_um",
"radius_min", "radius_over_error", …}``. ``informative`` is defined from the radius over
the observed error (≤ 10, :func:`piezolab.control.certificate.radius_verdict`).
``zoo`` is ``{plant: {reference: {controller: M}}}`` over every zoo member and
``robustness`` ``{plant: {"gain_minus_10pct": M, "gain_plus_10pct": M, "other_seed_model": M,
"gain_minus_10pct_tuned": M, "gain_plus_10pct_tuned": M}}``
(:mod:`benchmarks.tracking_zoo`: identification as a run would call it, six controllers
and the two IMCs with F tuned on their model, the XT reference, two rasters and three
steps on each member's rated stroke), with ``zoo_models`` (what each member's
identification gave), ``zoo_filters`` (the tuned F per member, reference and controller,
every candidate's score) and ``zoo_checks`` (the targets over the members whose model meets
the identification target, for XT's F and the tuned one).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from benchmarks.ident import make_records
from benchmarks.compound import identify_actuator, run_compound_experiment
from benchmarks.tracking_zoo import analytic_hammerstein, run_zoo
from piezolab.control.feedforward import FeedforwardPID
from piezolab.control.imc import IMCController
from piezolab.control.tracking import run_tracking
from piezolab.control.tuning import ziegler_nichols
from piezolab.datasets import Dataset
from piezolab.metrics import tracking_metrics, transition_time_ms
from piezolab.plants import make_plant
from piezolab.signals import XT_Y_SHIFT, design
from stack.settings import Settings

FS = 30000.0
INITIAL_OFFSET_UM = 3.0
A_F = {"sandwich": 0.355, "hammerstein": 0.517}  # XT 5.2
PAPER = {  # XT 5.2 (its Fig. 8), for comparison
    "pid": {"kp": 2.2381, "ki": 0.3857, "kd": 4.2733, "max_err_um": "> 1", "transition_ms": "> 170"},
    "ff_pid": {"kp": 3.2818, "ki": 0.5296, "kd": 2.1083, "max_err_um": 0.3, "transition_ms": "~30"},
    "hammerstein_imc": {"a_f": 0.517, "settle_ms": 20.0},
    "sandwich_imc": {"a_f": 0.355, "max_err_um": 0.05, "settle_ms": 3.0},
}
TARGETS = {"sandwich_imc.max_err_um": 0.05, "sandwich_imc.settle_ms": 3.0, "pid_over_sandwich_max_err": 10.0,
           "hammerstein_imc.settle_ms": "> sandwich_imc.settle_ms"}


def axis_records(axis: str, seed: int = 0) -> dict[str, Dataset]:
    """bench ident's records, played on ``axis``."""
    return make_records(seed, axis)


def identify_models(records: dict[str, Dataset], hammerstein: bool = True) -> dict[str, Any]:
    """The sandwich (selected family) and, if asked, the Hammerstein models of one axis."""
    from piezolab.identify.procedure import identify

    common = {"degenerate": records["degenerated"], "sweep": records["swept_sine"], "heldout": records["heldout"],
              "extra": [records["pulse_sweep"]]}
    start = time.perf_counter()
    sandwich = identify("sandwich", **common, options={"family": "auto"})
    out: dict[str, Any] = {"sandwich": sandwich.model, "sandwich_family": sandwich.report["family"],
                           "seconds": {"sandwich": time.perf_counter() - start}}
    if hammerstein:
        start = time.perf_counter()
        ham = identify("hammerstein", **common, options={"inverse": "all"})
        families = ham.report["families"]
        model, chosen = analytic_hammerstein(ham)
        out.update(hammerstein=model, hammerstein_family=chosen,
                   hammerstein_selected=ham.model, hammerstein_selected_family=ham.report["family"],
                   hammerstein_heldout_max_um={name: e["heldout_max_err_um"] for name, e in families.items()})
        out["seconds"]["hammerstein"] = time.perf_counter() - start
    return out


def _score(controllers: dict, references: dict, seed: int) -> tuple[dict, dict]:
    record = run_tracking(make_plant("xt-stage", seed=seed), controllers, references,
                          initial_offset_um=INITIAL_OFFSET_UM)
    metrics, extra = {}, {}
    for axis in controllers:
        r, y = record.scored(axis, "reference"), record.scored(axis, "measured")
        metrics[axis] = tracking_metrics(r, y, FS)
        extra[axis] = {"transition_ms": transition_time_ms(r, y, FS),
                       "max_err_position_um": float(np.max(np.abs((r - record.scored(axis, "position"))[300:]))),
                       "preposition_samples": record.preposition_samples,
                       "preposition_state": record.preposition_state,
                       "samples_at_limits": int(np.sum((record.columns[f"{axis}.command"] <= 0.0)
                                                       | (record.columns[f"{axis}.command"] >= 10.0)))}
    return metrics, extra


CC_ZOO_KEYS = ("max_err_um", "max_err_without_rbf_um", "radius_min", "radius_over_error", "ratio", "inputs",
               "dahl_length_um", "reference_scale", "inside_bound", "informative", "rms_err_um", "settle_ms")


def compound_on_every_actuator(seed: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """The compound controller, third pass, on ``cc-actuator`` and every cc zoo member.

    Each actuator is identified as a run would (records with its friction: the ratios from
    a multisine, the Dahl length from a slow sine; no plant constant is read), then run
    with the paper's inputs [x, f(x)] and with the Dahl inputs of the identified length.
    ``best_inputs`` is the one with the lower third-pass max error, named in ``inputs``.
    Returns (cc-actuator's {"paper_inputs", "dahl_inputs", "best_inputs"} in full, and
    ``{plant: {"paper_inputs": C, "best_inputs": C}}`` with C the ``CC_ZOO_KEYS``).
    """
    from piezolab.plants.cc_zoo import cc_zoo_members

    full, zoo = {}, {}
    for plant in ("cc-actuator", *cc_zoo_members()):
        estimator = identify_actuator(plant, seed)
        rows = {"paper_inputs": run_compound_experiment(seed=seed, plant=plant, inputs="paper", estimator=estimator)}
        if estimator.friction_length_um_ is not None:
            rows["dahl_inputs"] = run_compound_experiment(seed=seed, plant=plant, inputs="dahl", estimator=estimator)
        rows["best_inputs"] = min(rows.values(), key=lambda row: row["max_err_um"])
        if plant == "cc-actuator":
            full = rows
        zoo[plant] = {name: {key: rows[name][key] for key in CC_ZOO_KEYS} for name in ("paper_inputs", "best_inputs")}
        zoo[plant]["friction_fit"] = estimator.friction_fit_.to_dict()
    return full, zoo


def _describe(controller) -> dict[str, Any]:
    data = controller.to_json()
    keep = ("type", "kp", "ki", "kd", "a_f", "n", "form", "preview", "preview_samples", "delay")
    return {key: data[key] for key in keep if key in data}


def run(settings: Settings) -> dict:
    seed = settings.seed
    start = time.perf_counter()
    ref = {"x": design("xt_reference", {}, FS).samples,
           "y": design("xt_reference", {"shift": XT_Y_SHIFT}, FS).samples}
    models_x = identify_models(axis_records("x", seed))
    models_y = identify_models(axis_records("y", seed), hammerstein=False)
    zn = ziegler_nichols(models_x["sandwich"])
    gains = {"kp": zn.kp, "ki": zn.ki, "kd": zn.kd}
    sandwich_imc = lambda axis, models, **kw: IMCController(  # noqa: E731
        models["sandwich"], a_f=A_F["sandwich"], reference=ref[axis], **kw)
    controllers = {
        "pid": zn.pid(),
        "ff_pid": FeedforwardPID(models_x["hammerstein"], **gains, reference=ref["x"]),
        "hammerstein_imc": IMCController(models_x["hammerstein"], a_f=A_F["hammerstein"], reference=ref["x"]),
        "sandwich_imc": sandwich_imc("x", models_x),
    }
    extras_controllers = {
        "sandwich_imc_one_dof": sandwich_imc("x", models_x, form="one_dof"),
        "sandwich_imc_no_preview": sandwich_imc("x", models_x, preview=0),
        "ff_pid_sandwich_inverse": FeedforwardPID(models_x["sandwich"], **gains, reference=ref["x"]),
        "hammerstein_nn_imc": IMCController(models_x["hammerstein_selected"], a_f=A_F["hammerstein"],
                                            reference=ref["x"]),
    }
    x, details = {}, {}
    for name, controller in {**controllers, **extras_controllers}.items():
        metrics, extra = _score({"x": controller}, {"x": ref["x"]}, seed)
        x[name], details[name] = metrics["x"], extra["x"]
    xy_metrics, xy_extra = _score({"x": sandwich_imc("x", models_x), "y": sandwich_imc("y", models_y)}, ref, seed)
    compound_inputs, cc_zoo = compound_on_every_actuator(seed)
    compound = compound_inputs["best_inputs"]
    zoo = run_zoo(seed)

    main = {name: x[name] for name in controllers}
    sandwich = main["sandwich_imc"]
    checks = {
        "sandwich_imc.max_err_um": all(m["max_err_um"] <= 0.05 for m in (sandwich, *xy_metrics.values())),
        "sandwich_imc.settle_ms": all(m["settle_ms"] is not None and m["settle_ms"] <= 3.0
                                      for m in (sandwich, *xy_metrics.values())),
        "hammerstein_imc.settle_ms": main["hammerstein_imc"]["settle_ms"] is None
        or main["hammerstein_imc"]["settle_ms"] > sandwich["settle_ms"],
        "pid_over_sandwich_max_err": main["pid"]["max_err_um"] >= 10.0 * sandwich["max_err_um"],
    }
    return {
        "x": main,
        "xy": {"sandwich_imc": xy_metrics},
        "compound": compound,
        "compound_inputs": compound_inputs,
        "cc_zoo": cc_zoo,
        **zoo,
        "extras": {name: x[name] for name in extras_controllers},
        "details": {"x": details, "xy": {"sandwich_imc": xy_extra}},
        "controllers": {name: _describe(c) for name, c in {**controllers, **extras_controllers}.items()},
        "preview_samples": {name: int(getattr(c, "preview_samples", 0)) for name, c in controllers.items()},
        "tuning": zn.to_dict(),
        "models": {"x": {"sandwich_family": models_x["sandwich_family"],
                         "hammerstein_family": models_x["hammerstein_family"],
                         "hammerstein_selected_family": models_x["hammerstein_selected_family"],
                         "hammerstein_heldout_max_um": models_x["hammerstein_heldout_max_um"],
                         "fit_seconds": models_x["seconds"]},
                   "y": {"sandwich_family": models_y["sandwich_family"], "fit_seconds": models_y["seconds"]}},
        "reference": {"samples": len(ref["x"]), "y_shift": XT_Y_SHIFT, "initial_offset_um": INITIAL_OFFSET_UM,
                      "scored_after_ms": 10.0, "band_um": 0.1},
        "paper": PAPER,
        "targets": TARGETS,
        "checks": checks,
        "seed": seed,
        "seconds": time.perf_counter() - start,
    }


def _fmt(value, spec: str) -> str:
    return "—".rjust(int(spec.split(".")[0])) if value is None else format(value, spec)


ZOO_COLUMNS = (("pid", "pid"), ("ff_pid", "ff_ham"), ("ff_pid_sandwich_inverse", "ff_sw"),
               ("hammerstein_imc", "ham_imc"), ("hammerstein_delay_imc", "hamd_imc"), ("sandwich_imc", "sw_imc"),
               ("hammerstein_delay_imc_tuned", "hamd_F"), ("sandwich_imc_tuned", "sw_F"))


def zoo_table(result: dict) -> list[str]:
    """Max error (µm; settle ms for the steps) of each controller on each zoo member and reference."""
    if "zoo" not in result:
        return []
    head = (f"{'zoo plant':<22} {'max µm (steps: settle ms)':<13} "
            + " ".join(f"{label:>8}" for _, label in ZOO_COLUMNS))
    lines = ["", head, "-" * len(head)]
    for plant, refs in result["zoo"].items():
        model = result["zoo_models"][plant]
        lines.append(f"{plant:<22} model {model['sandwich_family']} "
                     f"{_fmt(model['sandwich_validation']['max_err_um'], '7.4f')} µm")
        for ref, rows in refs.items():
            if "skipped" in rows:
                lines.append(f"{'':<22} {ref:<13} ({rows['skipped']})")
                continue
            key = "settle_ms" if ref.startswith("step") else "max_err_um"
            lines.append(f"{'':<22} {ref:<13} " + " ".join(_fmt(rows.get(name, {}).get(key), '8.4f')
                                                             for name, _ in ZOO_COLUMNS))
        rob = result["robustness"][plant]
        lines.append(f"{'':<22} {'robust':<13} gain -10% {_fmt(rob['gain_minus_10pct']['max_err_um'], '7.4f')}, "
                     f"+10% {_fmt(rob['gain_plus_10pct']['max_err_um'], '7.4f')}, other seed "
                     f"{_fmt(rob['other_seed_model']['max_err_um'], '7.4f')}; F tuned: gain -10% "
                     f"{_fmt(rob.get('gain_minus_10pct_tuned', {}).get('max_err_um'), '7.4f')}, +10% "
                     f"{_fmt(rob.get('gain_plus_10pct_tuned', {}).get('max_err_um'), '7.4f')}")
    checks = result["zoo_checks"]
    lines.append(f"zoo checks over {len(checks['plants'])} members whose model meets "
                 f"{result['zoo_settings']['identification_target_um']} µm: " + ", ".join(
                     f"{k} {'ok' if v['ok'] else 'MISSED ' + ','.join(v['failing'])}"
                     for k, v in checks.items() if k != "plants"))
    return lines


def table(result: dict) -> str:
    lines = [f"{'X axis':<26} {'max err µm':>11} {'rms µm':>9} {'settle ms':>10} {'preview':>8}"]
    lines.append("-" * len(lines[0]))
    previews = result.get("controllers", {})
    rows = [(name, m) for name, m in result["x"].items()] + [(name, m) for name, m in result.get("extras", {}).items()]
    for name, m in rows:
        preview = previews.get(name, {}).get("preview_samples", 0)
        lines.append(f"{name:<26} {_fmt(m['max_err_um'], '11.4f')} {_fmt(m['rms_err_um'], '9.4f')} "
                     f"{_fmt(m['settle_ms'], '10.3f')} {preview:>8}")
    for axis, m in result["xy"]["sandwich_imc"].items():
        lines.append(f"{'xy sandwich_imc ' + axis:<26} {_fmt(m['max_err_um'], '11.4f')} {_fmt(m['rms_err_um'], '9.4f')} "
                     f"{_fmt(m['settle_ms'], '10.3f')}")
    c = result["compound"]
    lines.append(f"{'compound (cc-actuator)':<26} {_fmt(c.get('max_err_um'), '11.4f')} "
                 f"{_fmt(c.get('rms_err_um'), '9.4f')} {_fmt(c.get('settle_ms'), '10.3f')}")
    lines.append(f"{'compound, 3rd pass':<18} {'inputs':>6} {'max µm':>8} {'no u3 µm':>9} {'ratio':>6} "
                 f"{'ℓ µm':>6} {'radius':>7} {'r/err':>7}")
    for plant, rows in result.get("cc_zoo", {}).items():
        for name in ("paper_inputs", "best_inputs"):
            row = rows[name]
            length = "—" if row["dahl_length_um"] is None else f"{row['dahl_length_um']:.2f}"
            lines.append(f"{plant:<18} {row['inputs']:>6} {row['max_err_um']:8.4f} {row['max_err_without_rbf_um']:9.4f} "
                         f"{row['ratio']:6.2f} {length:>6} {row['radius_min']:7.3f} {row['radius_over_error']:7.1f}")
    lines.extend(zoo_table(result))
    t = result["tuning"]
    lines.append(f"ZN (classic) from the sandwich's linearisation: Ku {t['ultimate_gain']:.4f} V/µm, "
                 f"Pu {t['ultimate_period_samples']:.3f} samples → Kp {t['kp']:.4f}, Ki {t['ki']:.4f}, Kd {t['kd']:.4f}")
    lines.append("checks: " + ", ".join(f"{k} {'ok' if v else 'MISSED'}" for k, v in result["checks"].items()))
    return "\n".join(lines)
