"""``piezolab batch`` end to end: a small batch through the real stack (``piezolab up`` on free
ports), submitted as TOML over REST, followed to the end, and its report written.

The batch is small on purpose (an ARX identification on a short validation record, then a
PID tracking 1500 samples of the XT reference); the papers' batches run in ``make reproduce``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from stack.launch import free_port, settings_env, start_service, stop_process
from stack.settings import Settings

pytestmark = pytest.mark.service

REPO = Path(__file__).resolve().parents[2]
SMALL_BATCH = textwrap.dedent("""\
    name = "e2e-small"
    description = "ARX on a short validation record, then a PID on 50 ms of the XT reference"

    [[runs]]
    ref = "ident"
    kind = "identification"
    stage = "xt1"
    methods = ["arx"]

    [runs.axes.x.signals.validation]
    type = "xt_validation"
    params = { n_samples = 2000, n_pulses = 4 }

    [[runs]]
    ref = "pid"
    kind = "tracking"
    stage = "xt1"

    [runs.axes.x]
    controller = { type = "pid", kp = 0.39, ki = 0.12, kd = 0.31 }
    reference = { type = "xt_reference", params = { n_samples = 1500 } }
    initial_offset_um = 3.0
    """)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port())
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=180)
    try:
        yield settings
    finally:
        stop_process(process, timeout_s=30)


def _batch(settings: Settings, spec: Path, report_dir: Path, *extra: str) -> subprocess.CompletedProcess:
    """``piezolab batch`` as a user runs it (the CLI module from this checkout)."""
    return subprocess.run([sys.executable, "-m", "cli.main", "batch", str(spec), "--url",
                           f"http://127.0.0.1:{settings.http_port}", "--report-dir", str(report_dir), *extra],
                          cwd=REPO, env=settings_env(settings), capture_output=True, text=True, timeout=600)


def test_small_batch_runs_and_writes_its_report(stack, tmp_path):
    spec = tmp_path / "e2e-small.toml"
    spec.write_text(SMALL_BATCH)
    done = _batch(stack, spec, tmp_path / "reports")
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("batch batch-") and "2 runs queued" in lines[0]
    # A line per state change: each run is seen succeeding, the tracking run queued behind the first.
    assert any(line.split()[:2] == ["ident", "succeeded"] for line in lines)
    assert any(line.split()[:2] == ["pid", "succeeded"] for line in lines)

    out = tmp_path / "reports" / "e2e-small"
    report = json.loads((out / "report.json").read_text())
    assert report["batch"]["status"] == "succeeded" and report["failed"] == []
    rows = {(row["ref"], row["item"]): row for row in report["rows"]}
    assert set(rows) == {("ident", "arx"), ("pid", "pid")}
    assert 0 < rows[("ident", "arx")]["metrics"]["max_err_um"] < 50
    pid = rows[("pid", "pid")]
    assert [p["source"] for p in pid["paper"]] == ["XT Fig. 8(b)", "XT Fig. 8(b)"]
    assert pid["paper"][0]["ours"] == pid["metrics"]["max_err_um"]
    html = (out / "index.html").read_text()
    # Validation (measured vs ARX, and its error) and tracking (reference/measured, error, scored error).
    assert html.count("<svg") == 5
    assert "XT Fig. 7a" in html and "XT Fig. 8a" in html
    assert (out / "table.md").read_text().splitlines()[2].startswith("| run | axis |")


def test_a_failing_run_makes_the_exit_status_non_zero_and_says_why(stack, tmp_path):
    spec = tmp_path / "e2e-fails.toml"
    # Accepted at submission (the model reference names an earlier run), but that run produces
    # no sandwich model for the IMC: the tracking run fails, with the reason.
    spec.write_text(SMALL_BATCH.replace('name = "e2e-small"', 'name = "e2e-fails"').replace(
        'controller = { type = "pid", kp = 0.39, ki = 0.12, kd = 0.31 }',
        'controller = { type = "imc", model = "run:ident/x/arx", a_f = 0.355 }'))
    done = _batch(stack, spec, tmp_path / "reports")
    assert done.returncode == 1, done.stdout + done.stderr
    failed = [line for line in done.stdout.splitlines() if line.startswith("run pid ")]
    assert len(failed) == 1 and " failed: " in failed[0]
    report = json.loads((tmp_path / "reports" / "e2e-fails" / "report.json").read_text())
    assert [f["ref"] for f in report["failed"]] == ["pid"] and report["failed"][0]["reason"]


def test_a_spec_error_is_reported_before_anything_is_submitted(stack, tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text(SMALL_BATCH.replace('kind = "tracking"', 'kind = "trackin"'))
    done = _batch(stack, spec, tmp_path / "reports")
    assert done.returncode == 2
    assert "runs.1.kind: must be one of ['identification', 'tracking']" in done.stderr
