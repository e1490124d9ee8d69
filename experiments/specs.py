"""Batch specs in TOML (the form of ``POST /api/batches``, docs/rest.md): load and check the structure.

The backend validates every run fully (signals against the stage's ranges, controller
fields); this module checks what can be checked without a stage, so that a typo in a spec
fails before anything is submitted, with the field named:

* ``name`` (text), ``description`` (optional text), ``runs`` (a non-empty list of tables);
* each run: ``kind`` identification or tracking, ``stage``, ``axes`` (a non-empty table),
  an optional unique ``ref``;
* every model reference ``"run:<ref>/<axis>/<method>"`` names an *earlier* identification
  run of the batch, one of its axes and one of its methods.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from piezolab.identify.registry import DEFAULT_METHODS  # the one list of methods

KINDS = ("identification", "tracking")
MODEL_REFERENCE = re.compile(r"^run:(?P<ref>[A-Za-z0-9_-]+)/(?P<axis>[A-Za-z0-9_]+)/(?P<method>[A-Za-z0-9_]+)$")


class SpecError(ValueError):
    """A batch spec that cannot be submitted; the message starts with the field's path."""


def load_batch(path: str | Path) -> dict[str, Any]:
    """Parse and check a batch spec file; return it as the dict ``POST /api/batches`` takes."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise SpecError(f"{path}: cannot read the batch spec ({error.strerror})") from None
    return parse_batch(text, source=str(path))


def parse_batch(text: str, source: str = "<batch>") -> dict[str, Any]:
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise SpecError(f"{source}: not valid TOML: {error}") from None
    check_structure(spec)
    return spec


def check_structure(spec: dict[str, Any]) -> None:
    """Raise :class:`SpecError` naming the first field that is wrong."""
    if not isinstance(spec.get("name"), str) or not spec["name"].strip():
        raise SpecError("name: a batch needs a non-empty name (it names the report's directory)")
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", spec["name"]):
        raise SpecError(f"name: use letters, digits, '.', '_' and '-' only (a directory name), got {spec['name']!r}")
    if "description" in spec and not isinstance(spec["description"], str):
        raise SpecError("description: must be text")
    runs = spec.get("runs")
    if not isinstance(runs, list) or not runs:
        raise SpecError("runs: a batch needs at least one [[runs]] table")
    identifications: dict[str, dict[str, Any]] = {}
    refs: set[str] = set()
    for index, run in enumerate(runs):
        where = f"runs.{index}"
        if not isinstance(run, dict):
            raise SpecError(f"{where}: each run must be a table")
        if run.get("kind") not in KINDS:
            raise SpecError(f"{where}.kind: must be one of {list(KINDS)}, got {run.get('kind')!r}")
        if not isinstance(run.get("stage"), str) or not run["stage"]:
            raise SpecError(f"{where}.stage: the id of the stage the run plays on is required")
        axes = run.get("axes")
        if not isinstance(axes, dict) or not axes:
            raise SpecError(f"{where}.axes: at least one axis table is required")
        ref = run.get("ref")
        if ref is not None:
            if not isinstance(ref, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", ref):
                raise SpecError(f"{where}.ref: letters, digits, '_' and '-' only, got {ref!r}")
            if ref in refs:
                raise SpecError(f"{where}.ref: {ref!r} is already the ref of an earlier run")
            refs.add(ref)
        if run["kind"] == "tracking":
            for axis, axis_spec in axes.items():
                model = (axis_spec.get("controller") or {}).get("model") if isinstance(axis_spec, dict) else None
                _check_model_reference(model, f"{where}.axes.{axis}.controller.model", identifications)
        elif ref is not None:
            identifications[ref] = run


def _check_model_reference(model: Any, where: str, identifications: dict[str, dict[str, Any]]) -> None:
    if not isinstance(model, str) or not model.startswith("run:"):
        return  # a model id, or an inline model: the backend checks those
    match = MODEL_REFERENCE.match(model)
    if match is None:
        raise SpecError(f"{where}: a batch model reference reads 'run:<ref>/<axis>/<method>', got {model!r}")
    source = identifications.get(match["ref"])
    if source is None:
        raise SpecError(f"{where}: {model!r} names no earlier identification run (earlier refs: "
                        f"{sorted(identifications)})")
    if match["axis"] not in source["axes"]:
        raise SpecError(f"{where}: run {match['ref']!r} identifies axes {sorted(source['axes'])}, not "
                        f"{match['axis']!r}")
    methods = source.get("methods") or list(DEFAULT_METHODS)
    if match["method"] not in methods:
        raise SpecError(f"{where}: run {match['ref']!r} identifies {methods}, not {match['method']!r}")
