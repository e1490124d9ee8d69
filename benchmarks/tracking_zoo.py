"""The tracking comparison on every zoo plant, end to end (``zoo`` and ``robustness`` of bench tracking).

For each member of the plant zoo (:func:`piezolab.plants.zoo_members`), on its X axis:

1. **Identification as a run would call it**: bench zoo's records
   (:func:`benchmarks.zoo.make_records`: the paper's degenerated record and swept sine,
   the procedure's own pulse sweep, its held-out record; each from rest) through
   :func:`piezolab.identify.procedure.identify` — the sandwich with ``family="auto"``,
   the Hammerstein model with L1 = 1 (the paper's) and with L1 = the identified delay.
   For the Hammerstein IMC and ff-PID the family with an analytic Ĥ⁻¹ and the lowest
   held-out error is used (as in :mod:`benchmarks.tracking`). The sandwich's validation
   error (bench zoo's :func:`~benchmarks.zoo.score`) decides whether the plant counts
   for the targets.
2. **Controllers**, the same settings on every plant, none read from the plant:
   ``sandwich_imc`` (a_F 0.355, XT's), ``hammerstein_imc`` (L1 = 1) and
   ``hammerstein_delay_imc`` (L1 = delay), both a_F 0.517 (XT's), ``ff_pid`` with the
   delay-Hammerstein inverse and ``ff_pid_sandwich_inverse`` (the same PID), ``pid``
   (Ziegler–Nichols, classic rule, on the identified sandwich's linearisation; the
   ff-PIDs use the same gains). Previewing controllers look ahead by their model's delay.
   Beside them, ``sandwich_imc_tuned`` and ``hammerstein_delay_imc_tuned``: the same IMCs
   with F chosen on their own model for the reference
   (:func:`piezolab.control.imc_tuning.tune_imc_filter`: the model as the plant, the
   measurement noise estimated from the degenerated record, the L̂2 gain off by the
   model's relative RMS error on the held-out record); the choices are in ``"zoo_filters"``.
3. **References** (:func:`references`), placed in the plant's rated stroke (the range a
   stage reports for its references):

   - ``xt_reference``: XT's 5000-sample reference mapped affinely from its 10–40 µm onto
     10–90 % of the rated stroke; pre-positioned min(3 µm, r(0) − stroke low) below r(0)
     (XT: 3 µm), scored like :mod:`benchmarks.tracking` (after 10 ms; settle into ±0.1 µm);
   - ``raster_10hz`` / ``raster_100hz``: a triangle over 10–90 % of the stroke (one line up
     and one down per period: 10 and 100 Hz fundamental), each turnaround rounded over 5 %
     of the period by the C¹ parabola that joins the two lines; 3 / 10 periods;
     pre-positioned on r(0); max and RMS scored on the linear part of each line only;
   - ``step_1um`` / ``step_10um`` / ``step_30um``: held 5 ms at mid-stroke − s/2, then
     mid-stroke + s/2 for 45 ms; ``settle_ms`` into ±10 nm of the **noise-free** reading
     (the record's ``true`` column: at ±10 nm the sensor's own noise would decide),
     ``max_err_um`` the overshoot beyond the target (of the same noise-free reading),
     ``rms_err_um`` of r − y (measured) after the step. A step larger than 90 % of the stroke is not run (the row says so).
4. **Robustness** (sandwich IMC, XT reference): the model's L̂2 gain × 0.9 and × 1.1, and
   the model identified on the records of another noise seed (seed + 100).

M = ``{"max_err_um", "rms_err_um", "settle_ms"}``; ``None`` where not reached.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from benchmarks.zoo import make_records, score
from piezolab.control.feedforward import FeedforwardPID
from piezolab.control.imc import IMCController
from piezolab.control.imc_tuning import measurement_noise_um, relative_error, tune_imc_filter, with_l2_gain
from piezolab.control.tracking import run_tracking
from piezolab.control.tuning import ziegler_nichols
from piezolab.metrics import settle_time_ms, tracking_metrics
from piezolab.models import model_from_json
from piezolab.plants import make_plant, zoo_members
from piezolab.signals import design

FS = 30000.0
AXIS = "x"
A_F = {"sandwich": 0.355, "hammerstein": 0.517}  # XT 5.2, for every plant
XT_RANGE_UM = (10.0, 40.0)  # the XT reference's span (it is designed for xt-stage's 0–50 µm)
STROKE_FRACTION = (0.1, 0.9)  # references stay on 10–90 % of the rated stroke
RASTER = {"raster_10hz": (10.0, 3), "raster_100hz": (100.0, 10)}  # fundamental Hz, periods
ROUND_FRACTION = 0.05  # of the period, per turnaround
STEPS_UM = {"step_1um": 1.0, "step_10um": 10.0, "step_30um": 30.0}
STEP_HOLD_S, STEP_AFTER_S, STEP_BAND_UM = 0.005, 0.045, 0.01
ROBUSTNESS_SEED_OFFSET = 100
CONTROLLERS = ("pid", "ff_pid", "ff_pid_sandwich_inverse", "hammerstein_imc", "hammerstein_delay_imc", "sandwich_imc",
               "hammerstein_delay_imc_tuned", "sandwich_imc_tuned")
TUNED = {"sandwich_imc_tuned": "sandwich", "hammerstein_delay_imc_tuned": "hammerstein_delay"}  # → its model
BASELINES = tuple(name for name in CONTROLLERS if not name.startswith("sandwich_imc"))
IDENT_TARGET_UM = 0.1  # bench zoo's sandwich target: plants whose model meets it count for the tracking targets
TARGETS = {"xt_reference.sandwich_imc.max_err_um": 0.05, "xt_reference.sandwich_imc.settle_ms": 3.0,
           "raster_10hz.sandwich_imc.max_err_um": 0.1, "raster_100hz.sandwich_imc.max_err_um": 0.3,
           "best_baseline_over_sandwich_imc": 3.0, "robustness.gain.max_err_um": 0.2}


def triangular_raster(low: float, high: float, line_hz: float, periods: int, fs: float = FS,
                      round_fraction: float = ROUND_FRACTION) -> tuple[np.ndarray, np.ndarray]:
    """(r, linear): a triangle low → high → low at ``line_hz``, its turnarounds rounded.

    Each corner at t0 is replaced over |t − t0| ≤ w/2 (w = ``round_fraction`` of the
    period) by the parabola c − (v/w)(t − t0)², which meets both lines with their slope
    ±v (C¹), so the rounded corner stays v·w/4 inside the vertex. ``linear`` marks the
    samples outside every rounded window (the linear part of each line).
    """
    if not (high > low and line_hz > 0 and periods >= 1 and 0 < round_fraction < 0.5):
        raise ValueError(f"triangular_raster: need high > low, line_hz > 0, periods >= 1, 0 < round_fraction < 0.5; "
                         f"got {low}, {high}, {line_hz}, {periods}, {round_fraction}")
    period = 1.0 / line_hz
    t = np.arange(int(round(periods * period * fs)) + 1) / fs
    phase = (t / period) % 1.0  # 0 at the bottom corner, 0.5 at the top
    span = high - low
    r = low + span * (1.0 - np.abs(1.0 - 2.0 * phase))
    v, w = 2.0 * span / period, round_fraction * period
    nearest = np.round(t / (period / 2.0)) * (period / 2.0)  # the nearest corner's time
    tau = t - nearest
    inside = np.abs(tau) <= w / 2.0
    top = np.isclose((nearest / period) % 1.0, 0.5)
    bottom_corner = low + v * w / 4.0 + (v / w) * tau ** 2
    top_corner = high - v * w / 4.0 - (v / w) * tau ** 2
    r = np.where(inside, np.where(top, top_corner, bottom_corner), r)
    return r, ~inside


def references(stroke: tuple[float, float], fs: float = FS) -> dict[str, dict[str, Any]]:
    """The zoo's references on a stage of rated ``stroke`` (µm): name → {r, offset, scored, kind, …}."""
    lo, hi = float(stroke[0]), float(stroke[1])
    span = hi - lo
    low, high = lo + STROKE_FRACTION[0] * span, lo + STROKE_FRACTION[1] * span
    xt = design("xt_reference", {}, fs).samples
    r = low + (xt - XT_RANGE_UM[0]) * (high - low) / (XT_RANGE_UM[1] - XT_RANGE_UM[0])
    out: dict[str, dict[str, Any]] = {"xt_reference": {"kind": "xt", "r": r, "offset": min(3.0, float(r[0]) - lo)}}
    for name, (line_hz, periods) in RASTER.items():
        raster, linear = triangular_raster(low, high, line_hz, periods, fs)
        out[name] = {"kind": "raster", "r": raster, "offset": 0.0, "linear": linear}
    mid = 0.5 * (lo + hi)
    hold, after = int(round(STEP_HOLD_S * fs)), int(round(STEP_AFTER_S * fs))
    for name, size in STEPS_UM.items():
        if size > 0.9 * span:
            out[name] = {"kind": "step", "r": None, "skipped": f"{size:g} µm is more than 90 % of the rated stroke "
                                                               f"{span:.1f} µm"}
            continue
        step = np.concatenate([np.full(hold, mid - size / 2.0), np.full(after, mid + size / 2.0)])
        out[name] = {"kind": "step", "r": step, "offset": 0.0, "at": hold, "size": size}
    return out


def reference_metrics(spec: dict[str, Any], reference: np.ndarray, measured: np.ndarray, true: np.ndarray,
                      fs: float = FS) -> dict[str, float | None]:
    """M of one run on one of :func:`references` (see the module docstring for each kind)."""
    if spec["kind"] == "xt":
        m = tracking_metrics(reference, measured, fs)
        return {"max_err_um": m["max_err_um"], "rms_err_um": m["rms_err_um"], "settle_ms": m["settle_ms"]}
    error = reference - measured
    if spec["kind"] == "raster":
        skip = int(round(0.01 * fs))
        scored = np.abs(error[skip:][spec["linear"][skip:]])
        return {"max_err_um": float(scored.max()), "rms_err_um": float(np.sqrt(np.mean(scored ** 2))),
                "settle_ms": settle_time_ms(error, fs, 0.1)}
    at, target, size = spec["at"], float(reference[-1]), spec["size"]
    direction = np.sign(size)
    overshoot = float(max(0.0, np.max(direction * (true[at:] - target))))
    after = error[at:]
    return {"max_err_um": overshoot, "rms_err_um": float(np.sqrt(np.mean(after ** 2))),
            "settle_ms": settle_time_ms(reference[at:] - true[at:], fs, STEP_BAND_UM)}


def analytic_hammerstein(result) -> tuple[Any, str]:
    """The family with an analytic Ĥ⁻¹ and the lowest held-out error, of a Hammerstein fit."""
    families = result.report["families"]
    analytic = {name: entry for name, entry in families.items()
                if hasattr(model_from_json(entry["model"]).h, "inverse")}
    if not analytic:
        raise ValueError(f"no Hammerstein family with an analytic inverse among {sorted(families)}")
    chosen = min(analytic, key=lambda name: analytic[name]["heldout_max_err_um"])
    return model_from_json(families[chosen]["model"]), chosen


def identify_member(plant: str, seed: int) -> dict[str, Any]:
    """The models of ``plant``'s X axis from its own records, and how good they are."""
    from piezolab.identify.procedure import identify

    records, floor = make_records(plant, seed, AXIS)
    common = {"degenerate": records["degenerated"], "sweep": records["swept_sine"], "heldout": records["heldout"],
              "extra": [records["pulse_sweep"]]}
    out: dict[str, Any] = {"noise_floor_um": floor, "seconds": {}}
    start = time.perf_counter()
    sandwich = identify("sandwich", **common, options={"family": "auto"})
    out["seconds"]["sandwich"] = time.perf_counter() - start
    out["sandwich"], out["sandwich_family"] = sandwich.model, sandwich.report["family"]
    out["sandwich_validation"] = score(sandwich.model, records)
    out["noise_um"] = measurement_noise_um(records["degenerated"].y)  # what the tuned IMCs assume
    for method in ("hammerstein", "hammerstein_delay"):
        start = time.perf_counter()
        result = identify(method, **common, options={"inverse": "all"})
        out["seconds"][method] = time.perf_counter() - start
        out[method], out[f"{method}_family"] = analytic_hammerstein(result)
        out[f"{method}_validation"] = score(out[method], records)
    held = records["heldout"]
    for method in TUNED.values():  # the model's relative error, as its gain uncertainty
        out[f"{method}_gain_margin"] = relative_error(out[method], held.u, held.y)
    return out


def tuned_filter(models: dict[str, Any], method: str, reference: np.ndarray):
    """F of the IMC on ``models[method]`` chosen for ``reference`` (module docstring, step 2)."""
    return tune_imc_filter(models[method], reference, models["noise_um"],
                           gain_margin=models[f"{method}_gain_margin"])


def controllers(models: dict[str, Any], reference: np.ndarray, gains: dict[str, float],
                filters: dict[str, Any]) -> dict[str, Any]:
    """The controllers of the comparison, built for ``reference`` (their preview needs it);
    ``filters`` (controller → :class:`~piezolab.control.imc_tuning.FilterChoice`) for the tuned IMCs."""
    tuned = {name: IMCController(models[method], a_f=filters[name].a_f, n=filters[name].n, reference=reference)
             for name, method in TUNED.items()}
    return {
        "pid": ziegler_nichols(models["sandwich"]).pid(),
        "ff_pid": FeedforwardPID(models["hammerstein_delay"], **gains, reference=reference),
        "ff_pid_sandwich_inverse": FeedforwardPID(models["sandwich"], **gains, reference=reference),
        "hammerstein_imc": IMCController(models["hammerstein"], a_f=A_F["hammerstein"], reference=reference),
        "hammerstein_delay_imc": IMCController(models["hammerstein_delay"], a_f=A_F["hammerstein"],
                                               reference=reference),
        "sandwich_imc": IMCController(models["sandwich"], a_f=A_F["sandwich"], reference=reference),
        **tuned,
    }


def track(plant: str, seed: int, controller, spec: dict[str, Any]) -> dict[str, float | None]:
    """One run of ``controller`` on a fresh ``plant`` (X axis; Y held at 0 V), scored as ``spec`` says."""
    record = run_tracking(make_plant(plant, seed=seed), {AXIS: controller}, {AXIS: spec["r"]},
                          initial_offset_um=spec["offset"])
    return reference_metrics(spec, record.scored(AXIS, "reference"), record.scored(AXIS, "measured"),
                             record.scored(AXIS, "true"))


def _safe(run: Callable[[], dict]) -> dict[str, Any]:
    try:
        return run()
    except (ValueError, FloatingPointError, np.linalg.LinAlgError) as error:
        return {"max_err_um": None, "rms_err_um": None, "settle_ms": None, "error": f"{type(error).__name__}: {error}"}


def bench_member(plant: str, seed: int = 0) -> dict[str, Any]:
    """``{"models": …, "tracking": {reference: {controller: M}}, "robustness": {…}}`` of one zoo member."""
    start = time.perf_counter()
    models = identify_member(plant, seed)
    zn = ziegler_nichols(models["sandwich"])
    gains = {"kp": zn.kp, "ki": zn.ki, "kd": zn.kd}
    stroke = make_plant(plant, seed=seed).output_range
    refs = references(stroke)
    tracking: dict[str, dict[str, Any]] = {}
    filters: dict[str, dict[str, Any]] = {}
    for name, spec in refs.items():
        if spec["r"] is None:
            tracking[name] = {"skipped": spec["skipped"]}
            continue
        chosen = {label: tuned_filter(models, method, spec["r"]) for label, method in TUNED.items()}
        filters[name] = {label: choice.to_dict() for label, choice in chosen.items()}
        tracking[name] = {label: _safe(lambda c=c: track(plant, seed, c, spec))
                          for label, c in controllers(models, spec["r"], gains, chosen).items()}
    xt = refs["xt_reference"]
    xt_filter = filters["xt_reference"]["sandwich_imc_tuned"]
    other = identify_member(plant, seed + ROBUSTNESS_SEED_OFFSET)
    robustness = {
        "gain_minus_10pct": _safe(lambda: track(plant, seed, IMCController(
            with_l2_gain(models["sandwich"], 0.9), a_f=A_F["sandwich"], reference=xt["r"]), xt)),
        "gain_plus_10pct": _safe(lambda: track(plant, seed, IMCController(
            with_l2_gain(models["sandwich"], 1.1), a_f=A_F["sandwich"], reference=xt["r"]), xt)),
        "other_seed_model": _safe(lambda: track(plant, seed, IMCController(
            other["sandwich"], a_f=A_F["sandwich"], reference=xt["r"]), xt)),
        "gain_minus_10pct_tuned": _safe(lambda: track(plant, seed, IMCController(
            with_l2_gain(models["sandwich"], 0.9), a_f=xt_filter["a_f"], n=xt_filter["n"], reference=xt["r"]), xt)),
        "gain_plus_10pct_tuned": _safe(lambda: track(plant, seed, IMCController(
            with_l2_gain(models["sandwich"], 1.1), a_f=xt_filter["a_f"], n=xt_filter["n"], reference=xt["r"]), xt)),
        "other_seed": seed + ROBUSTNESS_SEED_OFFSET,
        "other_seed_family": other["sandwich_family"],
    }
    described = {"noise_floor_um": models["noise_floor_um"], "sandwich_family": models["sandwich_family"],
                 "sandwich_validation": models["sandwich_validation"],
                 "meets_identification_target": _meets(models["sandwich_validation"]),
                 "hammerstein_family": models["hammerstein_family"],
                 "hammerstein_validation": models["hammerstein_validation"],
                 "hammerstein_delay_family": models["hammerstein_delay_family"],
                 "hammerstein_delay_validation": models["hammerstein_delay_validation"],
                 "fit_seconds": models["seconds"], "tuning": zn.to_dict(),
                 "stroke_um": list(stroke), "noise_um": models["noise_um"],
                 "gain_margin": {m: models[f"{m}_gain_margin"] for m in TUNED.values()}}
    return {"models": described, "tracking": tracking, "robustness": robustness, "filters": filters,
            "seconds": time.perf_counter() - start}


def _meets(validation: dict[str, Any]) -> bool:
    err = validation.get("max_err_um")
    return err is not None and err <= IDENT_TARGET_UM


def _max(row: dict[str, Any]) -> float | None:
    return row.get("max_err_um") if isinstance(row, dict) else None


def checks(zoo: dict[str, dict[str, Any]], robustness: dict[str, dict[str, Any]],
           models: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Each target over the plants whose model meets the identification target (named in ``plants``)."""
    counted = [p for p, m in models.items() if m["meets_identification_target"]]

    def every(test: Callable[[str], bool]) -> dict[str, Any]:
        failing = [p for p in counted if not test(p)]
        return {"ok": bool(counted) and not failing, "failing": failing}

    def below(plant, reference, key, bound, name):
        value = zoo[plant].get(reference, {}).get(name, {}).get(key)
        return value is not None and value <= bound

    def margin(plant, name):
        rows = zoo[plant]["xt_reference"]
        own = _max(rows[name])
        best = min((v for v in (_max(rows[b]) for b in BASELINES) if v is not None), default=None)
        return own is not None and best is not None and best >= TARGETS["best_baseline_over_sandwich_imc"] * own

    def gain(plant, suffix):
        rows = robustness[plant]
        return all(_max(rows[k + suffix]) is not None and _max(rows[k + suffix]) <= TARGETS["robustness.gain.max_err_um"]
                   for k in ("gain_minus_10pct", "gain_plus_10pct"))

    out: dict[str, Any] = {"plants": counted}
    for name, suffix in (("sandwich_imc", ""), ("sandwich_imc_tuned", "_tuned")):  # XT's F, then F tuned on the model
        out.update({
            f"xt_reference.{name}.max_err_um": every(lambda p: below(p, "xt_reference", "max_err_um", 0.05, name)),
            f"xt_reference.{name}.settle_ms": every(lambda p: below(p, "xt_reference", "settle_ms", 3.0, name)),
            f"raster_10hz.{name}.max_err_um": every(lambda p: below(p, "raster_10hz", "max_err_um", 0.1, name)),
            f"raster_100hz.{name}.max_err_um": every(lambda p: below(p, "raster_100hz", "max_err_um", 0.3, name)),
            f"best_baseline_over_{name}": every(lambda p: margin(p, name)),
            f"robustness{suffix.replace('_', '.')}.gain.max_err_um": every(lambda p: gain(p, suffix)),
        })
    return out


def run_zoo(seed: int = 0, plants: list[str] | None = None) -> dict[str, Any]:
    """``{"zoo": {plant: {reference: {controller: M}}}, "robustness": {plant: …}, "zoo_models": …, "zoo_checks": …}``."""
    zoo, robustness, models, seconds, filters = {}, {}, {}, {}, {}
    for plant in plants or zoo_members():
        row = bench_member(plant, seed)
        zoo[plant], robustness[plant], models[plant] = row["tracking"], row["robustness"], row["models"]
        filters[plant] = row["filters"]
        seconds[plant] = row["seconds"]
        xt = row["tracking"]["xt_reference"]
        print(f"  {plant}: model {models[plant]['sandwich_validation']['max_err_um']} µm "
              f"({models[plant]['sandwich_family']}); XT ref sandwich IMC {_max(xt['sandwich_imc'])} µm "
              f"(F tuned on the model: {_max(xt['sandwich_imc_tuned'])}), "
              f"best baseline {min((v for v in (_max(xt[b]) for b in BASELINES) if v is not None), default=None)} µm "
              f"({row['seconds']:.0f} s)", flush=True)
    return {"zoo": zoo, "robustness": robustness, "zoo_models": models, "zoo_checks": checks(zoo, robustness, models),
            "zoo_filters": filters,
            "zoo_settings": {"axis": AXIS, "a_f": A_F, "stroke_fraction": STROKE_FRACTION, "raster": RASTER,
                             "round_fraction": ROUND_FRACTION, "steps_um": STEPS_UM, "step_band_um": STEP_BAND_UM,
                             "controllers": list(CONTROLLERS), "robustness_seed_offset": ROBUSTNESS_SEED_OFFSET,
                             "identification_target_um": IDENT_TARGET_UM, "targets": TARGETS},
            "zoo_seconds": seconds}
