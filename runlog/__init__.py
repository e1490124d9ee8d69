"""Run logs: one MCAP file per run (writer, reader, recovery); layout in docs/mcap-layout.md."""

from runlog.mcap_log import LAYOUT, RunLog, sample_time_ns
from runlog.read import RunData, RunLogError, read_run, recover

__all__ = ["LAYOUT", "RunData", "RunLog", "RunLogError", "read_run", "recover", "sample_time_ns"]
