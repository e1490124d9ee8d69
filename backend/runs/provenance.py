"""Where a model came from, and whether a tracking run may use it.

A model identified on one stage's axis describes that axis: another axis of the same stage,
or another stage, has other dynamics (on the simulated xt-stage the x sandwich made y's error
5x larger). So every model carries its origin — stage, axis, plant (simulated stages), the
run that recorded its data, method, hysteresis family, records, created time, name — and a
tracking run whose model comes from another stage or axis is refused unless its spec says
``"allow_foreign_model": true``.

The origin is the run store's row of the model (written when an identification run or
``POST /api/models`` queues the job) completed by the ident service's model record
(family, the procedure's provenance ``model.fitted_on["procedure"]``).
"""

from __future__ import annotations

from typing import Any

ALLOW_FOREIGN = "allow_foreign_model"


def origin(known: dict[str, Any] | None, record: dict[str, Any] | None) -> dict[str, Any]:
    """The REST fields of a model's origin, from its store row and its ident record (either may be missing)."""
    known = known or {}
    record = record or {}
    fitted_on = (record.get("model") or {}).get("fitted_on") or {}
    procedure = fitted_on.get("procedure") if isinstance(fitted_on, dict) else None
    procedure = procedure if isinstance(procedure, dict) else None
    family = (record.get("report") or {}).get("family") or (procedure or {}).get("family")
    return {"stage": known.get("stage"), "axis": known.get("axis"), "plant": known.get("plant"),
            "source_run": known.get("run_id"), "name": known.get("name") or record.get("name") or "",
            "created": known.get("created"), "family": family, "records": records_of(record),
            "procedure": procedure, "families": candidates_of(record), "warnings": warnings_of(record)}


def warnings_of(record: dict[str, Any]) -> list[str]:
    """What the procedure noticed about its records (its report's messages), for the operator."""
    outside = (record.get("report") or {}).get("validation_outside_identified_range")
    return [outside["message"]] if isinstance(outside, dict) and outside.get("message") else []


CANDIDATE_FIGURES = ("heldout_max_err_um", "heldout_rms_err_um", "identification_rms_um")


def candidates_of(record: dict[str, Any]) -> dict[str, dict[str, Any]] | None:
    """Every hysteresis family the sandwich procedure fitted, with its held-out errors (the one with
    the lowest is the model's ``family`` when it was ``auto``); None for the other methods."""
    families = (record.get("report") or {}).get("families")
    if not isinstance(families, dict):
        return None
    return {name: {key: figures.get(key) for key in CANDIDATE_FIGURES}
            for name, figures in families.items() if isinstance(figures, dict)}


def records_of(record: dict[str, Any]) -> list[dict[str, Any]]:
    """The records a model was fitted and scored on: role and dataset id, in the procedure's order."""
    refs = record.get("datasets") or {}
    out = [{"role": role, "dataset": refs[role]} for role in ("degenerate", "sweep") if refs.get(role)]
    out += [{"role": f"extra.{i}", "dataset": ref} for i, ref in enumerate(refs.get("extra") or [])]
    if refs.get("heldout"):
        out.append({"role": "heldout", "dataset": refs["heldout"]})
    if record.get("validation"):
        out.append({"role": "validation", "dataset": record["validation"]})
    return out


def foreign_reason(known: dict[str, Any] | None, stage: str, axis: str) -> str | None:
    """Why a model of this origin does not belong to ``stage``'s ``axis`` (None: it does, or its origin is unknown)."""
    if not known:
        return None
    where = []
    if known.get("stage") and known["stage"] != stage:
        where.append(f"stage {known['stage']!r}")
    if known.get("axis") and known["axis"] != axis:
        where.append(f"axis {known['axis']!r}")
    if not where:
        return None
    return (f"was identified on {' and '.join(where)}, not on stage {stage!r} axis {axis!r}; choose a model of this "
            f"axis, or set \"{ALLOW_FOREIGN}\": true in the spec to use it anyway")


def log_attachment(model_id: str, known: dict[str, Any] | None, record: dict[str, Any]) -> dict[str, Any]:
    """A model's JSON envelope as a run log attaches it, with its origin beside the envelope's fields
    (``"provenance"``: id, method and the REST origin fields; docs/mcap-layout.md)."""
    fields = {key: value for key, value in origin(known, record).items()
              if key not in ("procedure", "families", "warnings")}
    return {**record["model"], "provenance": {"id": model_id, "method": record.get("method"), **fields}}
