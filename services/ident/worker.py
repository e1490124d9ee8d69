"""One identification job: load its datasets, run the procedure, store the model."""

from __future__ import annotations

from typing import Any, Callable

from piezolab.identify.procedure import identify
from services.ident.store import IdentStore


def run_job(store: IdentStore, spec: dict[str, Any], progress: Callable[[float, str], None]) -> dict[str, Any]:
    refs = spec["datasets"]
    load = lambda ref: store.dataset(ref) if ref else None  # noqa: E731
    progress(0.0, "loading datasets")
    result = identify(
        spec["method"], degenerate=load(refs.get("degenerate")), sweep=load(refs["sweep"]),
        heldout=load(refs.get("heldout")), extra=[load(ref) for ref in refs.get("extra") or []],
        validation=load(spec.get("validation")),
        options=spec.get("options") or {}, progress=progress,
    )
    record = {
        "method": spec["method"], "name": spec.get("name", ""), "model": result.model.to_json(),
        "metrics": result.metrics, "report": result.report,
        "datasets": refs, "validation": spec.get("validation"), "options": spec.get("options") or {},
    }
    model_id = store.add_model(record)
    return {"model_id": model_id, "metrics": result.metrics}
