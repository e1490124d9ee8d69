"""``/api/datasets``: upload CSV or MCAP records to the identification service, list and read them.

The ident service parses and stores the file; a bad file is a 422 naming the field it
names (a CSV column like ``y``, ``t`` for a non-uniform time column, ``file``, ``fs``) and
nothing is stored.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Form, Response, UploadFile
from pydantic import BaseModel, Field

from backend.deps import SessionDep, SettingsDep
from backend.errors import ApiError, FieldErrorBody, NotFound, remote_error
from services.bus import keys, rpc
from services.bus.rpc import RemoteError
from services.ident.client import IdentClient
from services.ident.datasets import MAX_FILE_BYTES
from services.ident.messages import IdRef

router = APIRouter(prefix="/datasets", tags=["datasets"])

IDENT_TIMEOUT_S = 60.0  # a large file takes the service a while to parse


class DatasetPublic(BaseModel):
    id: str
    samples: int
    fs: float
    name: str
    source: str | None = None
    meta: dict[str, Any] = Field(default_factory=dict)


class DatasetsPublic(BaseModel):
    data: list[DatasetPublic]
    count: int


def ident_client(session, settings, timeout_s: float = IDENT_TIMEOUT_S) -> IdentClient:
    return IdentClient(session, settings.ident_id, timeout_s=timeout_s)


def ident_call(session, settings, topic: str, request: Any = None, timeout_s: float = IDENT_TIMEOUT_S) -> Any:
    """One query of the ident service; its error replies become API errors."""
    try:
        return rpc.call(session, keys.service("ident", settings.ident_id, topic), request, timeout_s=timeout_s)
    except RemoteError as error:
        raise remote_error(error) from None


def _dataset_public(info: dict[str, Any]) -> DatasetPublic:
    return DatasetPublic(id=info["id"], samples=info["samples"], fs=info["fs"], name=info.get("name", ""),
                         source=info.get("source"), meta=info.get("meta") or {})


@router.post("", response_model=DatasetPublic, status_code=201)
def create_dataset(
    response: Response, session: SessionDep, settings: SettingsDep,
    file: Annotated[UploadFile, File(description="CSV (header u,y and optionally t or k) or a piezolab MCAP run log.")],
    fs: Annotated[float | None, Form(gt=0, description="Sample rate, Hz (required for CSV; MCAP logs record it).")] = None,
    name: Annotated[str, Form(max_length=200, description="Name of the dataset (default: the file name).")] = "",
    axis: Annotated[str, Form(pattern=r"^[A-Za-z0-9_]+$", description="Axis of an MCAP log to take.")] = "x",
) -> DatasetPublic:
    limit = min(settings.max_upload_bytes, MAX_FILE_BYTES)  # the setting, within what the ident service takes
    data = file.file.read(limit + 1)
    if len(data) > limit:
        raise ApiError(413, "too_large", f"file: larger than {limit} bytes (setting max_upload_bytes)",
                       [FieldErrorBody(field="file", message=f"larger than {limit} bytes", limit=limit)])
    try:
        info = ident_client(session, settings).import_file(data, file.filename or "upload.csv", fs=fs, name=name,
                                                          axis=axis)
    except RemoteError as error:
        raise remote_error(error) from None
    response.headers["Location"] = f"/api/datasets/{info['id']}"
    return _dataset_public(info)


@router.get("", response_model=DatasetsPublic)
def read_datasets(session: SessionDep, settings: SettingsDep) -> DatasetsPublic:
    data = [_dataset_public(info) for info in ident_call(session, settings, "datasets/list")["data"]]
    return DatasetsPublic(data=data, count=len(data))


@router.get("/{dataset_id}", response_model=DatasetPublic)
def read_dataset(dataset_id: str, session: SessionDep, settings: SettingsDep) -> DatasetPublic:
    try:
        info = ident_call(session, settings, "datasets/get", IdRef(id=dataset_id))
    except ApiError as error:
        if error.status_code == 404:
            raise NotFound(f"dataset {dataset_id!r} not found") from None
        raise
    return _dataset_public(info)
