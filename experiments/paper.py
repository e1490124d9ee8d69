"""The papers' numbers that the batch reports put beside ours (from PAPER-NOTES.md).

XT = Xie & Tan 2013 (sandwich model, IMC), CC = Chen & Chen 2020 (compound control).
Each entry says where in the paper the number is (figure or theorem), the number as the
paper states it, and, where the statement is a number, that number and which way is
better, so that a report can say whether our figure is better or worse than the paper's.

Rows are matched to runs this way: an identification run's rows are its models, keyed
by method (``sandwich``, ``hammerstein``, ``pi``, ``arx``); a tracking run's row is keyed
by the run's ``ref`` in the batch (``pid``, ``ff_pid``, ``hammerstein_imc``,
``sandwich_imc``, ``sandwich_imc_xy``, ``compound``), which the specs in this directory
use. A run with another ref has no paper row.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

Better = Literal["lower", "positive", "none"]


@dataclass(frozen=True)
class PaperNumber:
    """One number of a paper, as stated, with its source."""

    metric: str  # the key of our metric it compares with (max_err_um, settle_ms, gamma, ...)
    stated: str  # the paper's words: "< 0.03", "up to 3.0", "> 170 (transition time)"
    source: str  # "XT Fig. 7", "CC Theorem 1"
    value: float | None = None  # the number in ``stated``, when there is one
    better: Better = "lower"  # lower: smaller is better (errors, times); positive: must be > 0
    note: str = ""

    def to_json(self) -> dict:
        return asdict(self)


_XT_VALIDATION = "XT Fig. 7 (validation signal with ±10 V pulses)"

IDENTIFICATION: dict[str, list[PaperNumber]] = {
    "sandwich": [PaperNumber("max_err_um", "< 0.03", _XT_VALIDATION, 0.03, note="even with the pulses")],
    "hammerstein": [PaperNumber("max_err_um", "up to 0.4 (typically ±0.1)", _XT_VALIDATION, 0.4,
                                note="L1 = 1; largest at high frequency and at the pulses")],
    "pi": [PaperNumber("max_err_um", "up to 3.0", _XT_VALIDATION, 3.0, note="200 play operators, RLS weights")],
    "arx": [],  # not in the paper: a linear baseline of ours
    "second_order": [],  # CC eq. 3's linear part: the paper gives no plant numbers (PLANT.md sets them)
}

TRACKING: dict[str, list[PaperNumber]] = {
    "pid": [PaperNumber("max_err_um", "> 1", "XT Fig. 8(b)", 1.0,
                        note="ZN, trimmed: Kp 2.2381, Ki 0.3857, Kd 4.2733 (ours: ZN untrimmed)"),
            PaperNumber("settle_ms", "> 170 (transition time)", "XT Fig. 8(b)", 170.0)],
    "ff_pid": [PaperNumber("max_err_um", "0.3", "XT Fig. 8(b)", 0.3, note="Kp 3.2818, Ki 0.5296, Kd 2.1083"),
               PaperNumber("settle_ms", "~30 (transition time)", "XT Fig. 8(b)", 30.0)],
    "hammerstein_imc": [PaperNumber("settle_ms", "20 (into ±0.1 µm from a 3 µm offset)", "XT Fig. 8(c)", 20.0,
                                    note="a_F = 0.517, n = 1")],
    "sandwich_imc": [PaperNumber("max_err_um", "0.05 (tracking accuracy)", "XT Fig. 8(b)", 0.05,
                                 note="a_F = 0.355, n = 1"),
                     PaperNumber("settle_ms", "3 (into ±0.1 µm from a 3 µm offset)", "XT Fig. 8(c)", 3.0)],
    "sandwich_imc_xy": [PaperNumber("max_err_um", "shown, not stated (X: 0.05)", "XT Fig. 8(d)", None, "none",
                                    note="Y reference r(k + 79)")],
    "compound": [PaperNumber("gamma", "> 0 (Theorem 1's condition)", "CC Theorem 1", 0.0, "positive",
                             note="γ = λmin(Q + PBR⁻¹BᵀP) − η λmax(PBBᵀP)"),
                 PaperNumber("bound", "√(α/γ), no number given", "CC Theorem 1", None, "none",
                             note="the paper gives no plant numbers (PLANT.md sets them)"),
                 PaperNumber("max_err_um", "not given (no plant numbers)", "CC §5", None, "none")],
}


def paper_numbers(kind: str, key: str) -> list[PaperNumber]:
    """The paper's numbers of one row: ``kind`` identification (key: method) or tracking (key: ref)."""
    table = IDENTIFICATION if kind == "identification" else TRACKING
    return list(table.get(key, []))


def verdict(number: PaperNumber, ours: float | None) -> str:
    """"better", "worse", "meets" (γ > 0) or "" when there is nothing to compare."""
    if ours is None or number.value is None or number.better == "none":
        return ""
    if number.better == "positive":
        return "meets" if ours > 0 else "fails"
    return "better" if ours < number.value else "worse" if ours > number.value else "equal"
