"""The identification service's records on disk: datasets (npz + json) and models (json).

Under ``<data_dir>/ident/<service id>/``; written atomically (temp file + rename) so a
crash never leaves half a record. Ids are short random hex strings.
"""

from __future__ import annotations

import json
import secrets
import threading
from pathlib import Path
from typing import Any

import numpy as np

from piezolab.datasets import Dataset
from services.files import atomic_write


class IdentStore:
    def __init__(self, root: Path) -> None:
        self.datasets_dir = root / "datasets"
        self.models_dir = root / "models"
        self.datasets_dir.mkdir(parents=True, exist_ok=True)
        self.models_dir.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    # -- datasets -------------------------------------------------------------------
    def add_dataset(self, dataset: Dataset) -> dict[str, Any]:
        dataset_id = "ds-" + secrets.token_hex(6)
        info = {"id": dataset_id, "name": dataset.name, "samples": dataset.n_samples, "fs": dataset.fs,
                "source": dataset.source, "meta": dataset.meta}
        with self._lock:
            buffer = _npz_bytes(u=dataset.u, y=dataset.y)
            atomic_write(self.datasets_dir / f"{dataset_id}.npz", buffer)
            atomic_write(self.datasets_dir / f"{dataset_id}.json", json.dumps(info).encode())
        return info

    def dataset(self, dataset_id: str) -> Dataset:
        info = self.dataset_info(dataset_id)
        with np.load(self.datasets_dir / f"{dataset_id}.npz") as arrays:
            return Dataset(arrays["u"], arrays["y"], info["fs"], name=info["name"], source=info["source"], meta=info["meta"])

    def dataset_info(self, dataset_id: str) -> dict[str, Any]:
        path = self.datasets_dir / f"{_safe(dataset_id)}.json"
        if not path.exists():
            raise KeyError(f"dataset {dataset_id!r} not found")
        return json.loads(path.read_text())

    def datasets(self) -> list[dict[str, Any]]:
        return [json.loads(p.read_text()) for p in sorted(self.datasets_dir.glob("ds-*.json"))]

    # -- models -----------------------------------------------------------------------
    def add_model(self, record: dict[str, Any]) -> str:
        model_id = "m-" + secrets.token_hex(6)
        record = {**record, "id": model_id}
        with self._lock:
            atomic_write(self.models_dir / f"{model_id}.json", json.dumps(record).encode())
        return model_id

    def model(self, model_id: str) -> dict[str, Any]:
        path = self.models_dir / f"{_safe(model_id)}.json"
        if not path.exists():
            raise KeyError(f"model {model_id!r} not found")
        return json.loads(path.read_text())

    def models(self) -> list[dict[str, Any]]:
        return [{key: value for key, value in json.loads(p.read_text()).items() if key != "models"}
                for p in sorted(self.models_dir.glob("m-*.json"))]


def _safe(identifier: str) -> str:
    if not identifier.replace("-", "").isalnum():
        raise KeyError(f"{identifier!r} is not a valid id")
    return identifier


def _npz_bytes(**arrays: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()
