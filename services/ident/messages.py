"""Requests of the identification service (the REST layer reuses them for /api/models)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from piezolab.identify.procedure import check_options
from piezolab.identify.registry import FAMILY_CHOICES, METHOD_NAMES


# second_order: CC eq. 3's continuous linear part (m/T, c/T, k/T), the compound controller's model.
Method = Literal[METHOD_NAMES]  # piezolab.identify.registry: the one list


class Strict(BaseModel):
    # NaN and infinities are refused like unknown fields: JSON parsers accept them, no job means them.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# A dataset id as the store makes them (letters, digits and -): checked where a request names one,
# so a bad id is a 422 naming its field rather than a lookup that cannot succeed.
DatasetId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9-]+$")]


class DatasetRefs(Strict):
    degenerate: DatasetId | None = Field(None, description="Step-1 record (degenerated excitation); sandwich only.")
    sweep: DatasetId = Field(description="Full-range record (swept sine): step 2 of the sandwich, the whole fit of the others.")
    heldout: DatasetId | None = Field(None, description="Record for choosing the hysteresis family (not the validation record).")
    extra: list[DatasetId] = Field(default_factory=list, max_length=16,
                             description="Further identification records for step 2 (e.g. the sweep with pulses).")


FAMILIES = FAMILY_CHOICES  # the sandwich's hysteresis families (piezolab.identify.registry)


class JobRequest(Strict):
    method: Method
    datasets: DatasetRefs
    validation: DatasetId | None = Field(None, description="Dataset scored after the fit (free-run simulation).")
    options: dict[str, Any] = Field(default_factory=dict, description="Estimator settings, e.g. {'family': 'auto'}.")
    name: str = ""

    @model_validator(mode="after")
    def _options_are_the_methods(self) -> "JobRequest":
        # Checked here, not only by the backend: a job may come straight from the bus.
        check_options(self.method, self.options)
        return self

    @model_validator(mode="after")
    def _sandwich_needs_both_records(self) -> "JobRequest":
        if self.method == "sandwich" and not self.datasets.degenerate:
            raise ValueError("datasets.degenerate: a sandwich needs the degenerated (step-1) record as well as the sweep")
        return self



class IdRef(Strict):
    id: str


class DatasetImport(Strict):
    """Sent as the query's attachment; the payload is the file's bytes."""

    filename: str
    fs: float | None = Field(None, gt=0, description="Sample rate, Hz (CSV needs it; MCAP logs record it).")
    name: str = ""
    axis: str = "x"
