"""``piezolab bench zoo``: the identification procedure on stages it was not written for.

For every member of the plant zoo (:func:`piezolab.plants.zoo_members`: two-axis piezo
stages of other hysteresis forms, drivers, flexures, creep and sensor offsets) and, as a
reference row, ``xt-stage``: the same records as ``bench ident`` played on the member's X
axis (each from rest through a fresh plant, seeds 0, 1, 2, …), every method fitted on the
same identification records and scored alike on the member's **own** validation record
(the paper's u_v design with ±10 V pulses at member-specific positions, and the same
without pulses).

Records (named in the JSON): the paper's ``degenerated`` and ``swept_sine``; what the
procedure proposes besides (:func:`piezolab.identify.step2.identification_signals`):
``pulse_sweep`` to identify on and ``heldout`` to choose the structure and the family on.
``paper_records_only`` repeats the sandwich with the paper's two records alone (a lab
that uploads two CSVs): the last quarter of the sweep is then held out.

JSON (a contract): ``{"plants": {name: {"noise_floor_um", "selected", "sandwich": M,
"families": {family: M}, "arx": M, "sysidentpy_narx": M, "fit_seconds", …}}, "summary":
{"worst_sandwich_max_err_um", "median_sandwich_max_err_um", "worst_arx_over_sandwich",
"worst_floor_ratio", …}}`` with M = ``{"max_err_um", "rms_err_um",
"max_err_nopulse_um"}``. The sysidentpy peer runs a reduced grid here
(:data:`PEER_SETTINGS`: its full grid takes ~200 s a plant); ``bench ident`` runs it whole.
"""

from __future__ import annotations

import hashlib
import statistics
import time
from typing import Any

import numpy as np

from piezolab.datasets import Dataset, make_dataset
from piezolab.identify.step2 import identification_signals
from piezolab.metrics import validation_metrics
from piezolab.models import model_from_json
from piezolab.plants import make_plant, noise_floor_um, zoo_members
from piezolab.signals import design
from stack.settings import Settings

FS = 30000.0
AXIS = "x"
IDENTIFICATION = ("degenerated", "swept_sine", "pulse_sweep")
RECORDS = (*IDENTIFICATION, "heldout", "validation", "validation_nopulse")
BASELINES = ("hammerstein", "hammerstein_delay", "pi", "arx")
TARGETS = {"sandwich.max_err_um": 0.1, "paper_records_only.max_err_um": 0.2, "arx_over_sandwich": 10.0,
           "fit_seconds": 10.0, "selected_over_best_family": 1.2}
# The peer's grid, reduced (degree ≤ 2, FROLS' own AIC size, no refinement stage).
PEER_SETTINGS = {"degrees": [1, 2], "sizes": ["aic"], "refine_top": 0, "refine_variants": []}


def validation_seed(plant: str) -> int:
    """Each member's own validation pulses: a seed from its name (stable across runs and machines)."""
    return int.from_bytes(hashlib.sha256(plant.encode()).digest()[:4], "little") % 1000 + 10


def make_records(plant: str, seed: int = 0, axis: str = AXIS) -> tuple[dict[str, Dataset], float]:
    """(records, noise floor on the validation record) of ``plant``, each record from rest."""
    commands = identification_signals(FS)
    commands["validation"] = design("xt_validation", {"seed": validation_seed(plant)}, FS).samples
    commands["validation_nopulse"] = design("xt_validation", {"n_pulses": 0}, FS).samples
    records, floor = {}, float("nan")
    for offset, name in enumerate(RECORDS):
        stage = make_plant(plant, seed=seed + offset)
        u = np.asarray(commands[name], dtype=np.float64)
        record = stage.run(np.column_stack([u if a == axis else np.zeros_like(u) for a in stage.axes]))
        columns = record.columns
        if name == "validation" and f"{axis}.sensor_true" in columns:
            floor = noise_floor_um(record, axis)
        records[name] = make_dataset(columns[f"{axis}.applied"], columns[f"{axis}.measured"], FS, name=name,
                                     source="stage", meta={"plant": plant, "axis": axis, "seed": seed + offset})
    if not np.isfinite(floor):  # a reference plant: its sensor adds noise to the position only
        stage = make_plant(plant, seed=seed + RECORDS.index("validation"))
        u = records["validation"].u
        columns = stage.run(np.column_stack([u if a == axis else np.zeros_like(u) for a in stage.axes])).columns
        floor = float(np.max(np.abs(columns[f"{axis}.measured"] - columns[f"{axis}.position"])))
    return records, floor


def score(model: Any, records: dict[str, Dataset]) -> dict[str, float | None]:
    """M: max and RMS error with pulses, max error without, free run from rest."""
    out: dict[str, float | None] = {}
    for key, name in (("", "validation"), ("_nopulse", "validation_nopulse")):
        try:
            m = validation_metrics(records[name].y, model.simulate(records[name].u))
            out[f"max_err{key}_um"], rms = m.max_err_um, m.rms_err_um
        except (ValueError, FloatingPointError):
            out[f"max_err{key}_um"], rms = None, None
        if not key:
            out["rms_err_um"] = rms
    return {k: (None if v is None or not np.isfinite(v) else float(v)) for k, v in out.items()}


def bench_plant(plant: str, seed: int = 0, *, peer: bool = True) -> dict[str, Any]:
    from piezolab.identify.procedure import identify, outside_identified_range

    records, floor = make_records(plant, seed)
    ident = [records[n] for n in IDENTIFICATION]
    row: dict[str, Any] = {"noise_floor_um": floor}
    try:
        from piezolab.plants import PLANTS

        row["description"] = PLANTS[plant].describe() if hasattr(PLANTS[plant], "describe") else plant
    except Exception:  # noqa: BLE001 - a description is a courtesy
        row["description"] = plant
    start = time.perf_counter()
    try:
        result = identify("sandwich", degenerate=ident[0], sweep=ident[1], heldout=records["heldout"],
                          extra=ident[2:])
        row["fit_seconds"] = time.perf_counter() - start
        row["sandwich"] = score(result.model, records)
        row["selected"] = result.report["family"]
        row["structure"] = result.report["structure"]
        row["offset_um"] = result.report["offset_um"]
        row["families"] = {name: {**score(model_from_json(entry["model"]), records),
                                  "heldout_max_err_um": entry["heldout_max_err_um"]}
                           for name, entry in result.report["families"].items()}
        row["failed_families"] = result.report["failed"]
        row["structures"] = [{"label": s["label"], "heldout_rms_err_um": s.get("heldout_rms_err_um"),
                              "chosen": s.get("chosen", False)} for s in result.report["structures"]]
    except ValueError as error:
        row["fit_seconds"] = time.perf_counter() - start
        row["sandwich"] = {"max_err_um": None, "rms_err_um": None, "max_err_nopulse_um": None}
        row["error"] = str(error)
    start = time.perf_counter()
    try:
        paper = identify("sandwich", degenerate=records["degenerated"], sweep=records["swept_sine"])
        row["paper_records_only"] = {**score(paper.model, records), "selected": paper.report["family"],
                                     "fit_seconds": time.perf_counter() - start,
                                     # the validation record's commands beyond these two records' range
                                     "validation_outside_identified_range": outside_identified_range(
                                         records["validation"].u, [records["degenerated"], records["swept_sine"]])}
    except ValueError as error:
        row["paper_records_only"] = {"max_err_um": None, "error": str(error)}
    for method in BASELINES:
        start = time.perf_counter()
        try:
            fitted = identify(method, degenerate=ident[0], sweep=ident[1], heldout=records["heldout"],
                              extra=ident[2:])
            row[method] = {**score(fitted.model, records), "fit_seconds": time.perf_counter() - start}
        except ValueError as error:
            row[method] = {"max_err_um": None, "error": str(error)}
    if peer:
        row["sysidentpy_narx"] = _peer(records)
    return row


def _peer(records: dict[str, Dataset]) -> dict[str, Any]:
    from benchmarks.peers.sysidentpy_narx import ensure_peer_venv, run_peer

    ensure_peer_venv()
    sweep = (np.concatenate([records["swept_sine"].u, records["pulse_sweep"].u]),
             np.concatenate([records["swept_sine"].y, records["pulse_sweep"].y]))
    result = run_peer({"sweep": sweep, "validation": (records["validation"].u, records["validation"].y),
                       "validation_nopulse": (records["validation_nopulse"].u, records["validation_nopulse"].y)},
                      fs=FS, settings=PEER_SETTINGS)
    return {k: result.get(k) for k in ("max_err_um", "rms_err_um", "max_err_nopulse_um", "fit_seconds", "diverged",
                                       "settings")}


def summarise(plants: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The summary over the zoo members (the reference row ``xt-stage`` excluded)."""
    members = {n: r for n, r in plants.items() if n != "xt-stage"}
    errs = {n: r["sandwich"]["max_err_um"] for n, r in members.items()}
    known = [e for e in errs.values() if e is not None]
    worst = max(known) if len(known) == len(errs) and known else None

    def ratio(r, key):
        a, s = (r.get(key) or {}).get("max_err_um"), r["sandwich"]["max_err_um"]
        return None if a is None or not s else a / s

    arx = [ratio(r, "arx") for r in members.values()]
    floors = [r["sandwich"]["max_err_um"] / r["noise_floor_um"] if r["sandwich"]["max_err_um"] else None
              for r in members.values()]
    paper = [(r.get("paper_records_only") or {}).get("max_err_um") for r in members.values()]
    chosen = []
    for r in members.values():
        fams = [m["max_err_um"] for m in (r.get("families") or {}).values() if m.get("max_err_um") is not None]
        if fams and r["sandwich"]["max_err_um"] is not None:
            chosen.append(r["sandwich"]["max_err_um"] / min(fams))
    fits = [r.get("fit_seconds") for r in members.values()]
    return {
        "members": len(members),
        "worst_sandwich_max_err_um": worst,
        "median_sandwich_max_err_um": statistics.median(known) if known else None,
        "worst_arx_over_sandwich": min((a for a in arx if a is not None), default=None),
        "worst_floor_ratio": max((f for f in floors if f is not None), default=None),
        "worst_paper_records_only_max_err_um": max((p for p in paper if p is not None), default=None)
        if all(p is not None for p in paper) else None,
        "worst_selected_over_best_family": max(chosen, default=None),
        "worst_fit_seconds": max((f for f in fits if f is not None), default=None),
        "members_within_target": sum(1 for e in known if e <= TARGETS["sandwich.max_err_um"]),
        "failures": sorted(n for n, r in members.items() if r["sandwich"]["max_err_um"] is None),
    }


def run(settings: Settings, plants: list[str] | None = None, peer: bool = True) -> dict:
    names = plants or ["xt-stage", *zoo_members()]
    results = {}
    for name in names:
        start = time.perf_counter()
        results[name] = bench_plant(name, seed=settings.seed, peer=peer)
        results[name]["bench_seconds"] = time.perf_counter() - start
        print(f"  {name}: sandwich {results[name]['sandwich']['max_err_um']} µm "
              f"({results[name].get('selected')}, {results[name].get('fit_seconds', 0):.1f} s)", flush=True)
    return {
        "plants": results,
        "summary": summarise(results),
        "axis": AXIS,
        "identification_records": list(IDENTIFICATION),
        "selection_record": "heldout",
        "paper_records": ["degenerated", "swept_sine"],
        "targets": TARGETS,
    }


def table(result: dict) -> str:
    def f(v, spec=".4f"):
        return "—" if v is None else format(v, spec)

    lines = [f"{'plant':<24} {'floor':>7} {'sandwich':>9} {'family':>8} {'paper2':>8} {'ham':>8} {'ham_d':>8} "
             f"{'pi':>8} {'arx':>8} {'narx':>8} {'fit s':>6}"]
    lines.append("-" * len(lines[0]))
    for name, r in result["plants"].items():
        g = lambda key: (r.get(key) or {}).get("max_err_um")  # noqa: E731
        lines.append(f"{name:<24} {f(r['noise_floor_um'])} {f(r['sandwich']['max_err_um']):>9} "
                     f"{str(r.get('selected')):>8} {f(g('paper_records_only')):>8} {f(g('hammerstein')):>8} "
                     f"{f(g('hammerstein_delay')):>8} {f(g('pi')):>8} {f(g('arx')):>8} "
                     f"{f(g('sysidentpy_narx')):>8} {f(r.get('fit_seconds'), '6.1f')}")
    s = result["summary"]
    lines.append(f"worst sandwich {f(s['worst_sandwich_max_err_um'])} µm, median {f(s['median_sandwich_max_err_um'])}"
                 f" µm, {s['members_within_target']}/{s['members']} within {TARGETS['sandwich.max_err_um']} µm; "
                 f"worst ARX/sandwich {f(s['worst_arx_over_sandwich'], '.1f')}; worst floor ratio "
                 f"{f(s['worst_floor_ratio'], '.1f')}")
    return "\n".join(lines)
