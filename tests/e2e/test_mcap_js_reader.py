"""A run log read by @mcap/core (npm, the library Foxglove reads MCAP with) and by the
Python ``mcap`` reader: both find every sample of the run (issue 5 item 4).

The JavaScript side is frontend/tools/read-mcap.mjs, run with node from the frontend's own
npm install (``make setup`` runs ``npm ci`` in frontend/).
"""

import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from runlog import RunLog

REPO = Path(__file__).resolve().parents[2]
READER = REPO / "frontend" / "tools" / "read-mcap.mjs"
FS = 30_000.0
N = 4_321  # not a multiple of the block size: the last block is short
BLOCK = 500
SPLIT = 1_700  # two writes; blocks do not span a write
BLOCK_MESSAGES = -(-SPLIT // BLOCK) + -(-(N - SPLIT) // BLOCK)


def _columns(n: int) -> dict[str, np.ndarray]:
    k = np.arange(n, dtype=np.float64)
    columns = {}
    for i, axis in enumerate("xy"):
        columns[f"{axis}.command"] = 5.0 + 4.0 * np.sin(k * 1e-3 + i)
        columns[f"{axis}.measured"] = 20.0 + 10.0 * np.cos(k * 7e-4 + i)
        columns[f"{axis}.reference"] = 20.0 + 10.0 * np.sin(k * 7e-4 + i)
        columns[f"{axis}.w1"] = np.sin(k * 2e-4) ** 3  # a true internal signal (/<axis>/internal)
    columns["x.measured"][7] = np.nan  # written as null: still a sample
    columns["y.command"][11] = np.inf  # written as 1e999
    return columns


def _read_with_node(path: Path) -> dict:
    node = shutil.which("node")
    assert node, "node is not on PATH (the console build needs it too)"
    assert (REPO / "frontend" / "node_modules" / "@mcap" / "core").is_dir(), \
        "frontend/node_modules is missing: run `make setup` (npm ci in frontend/)"
    done = subprocess.run([node, str(READER), str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _read_with_python(path: Path) -> tuple[Counter, Counter, list[str], list[str]]:
    messages, samples = Counter(), Counter()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            messages[channel.topic] += 1
            if channel.topic.endswith("/block"):
                values = json.loads(message.data)["values"]
                samples[channel.topic] += len(values) if isinstance(values, list) else len(next(iter(values.values())))
        metadata = [record.name for record in reader.iter_metadata()]
        attachments = [record.name for record in reader.iter_attachments()]
    return messages, samples, metadata, attachments


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    columns = _columns(N)
    with RunLog(path, run_id="js1", spec={"kind": "tracking", "stage": "xt1"}, fs=FS, t0_ns=1_700_000_000 * 10**9,
                block_samples=BLOCK) as log:
        log.write_columns({name: values[:SPLIT] for name, values in columns.items()}, 0)
        log.write_columns({name: values[SPLIT:] for name, values in columns.items()}, SPLIT)
        log.write_progress(N, N)
        log.write_event("succeeded")
        log.attach_model("sandwich", {"schema": "piezolab.model/1", "type": "lti", "params": {"b": [1.0], "a": [1.0]}})
    return path


def test_both_readers_find_every_sample_of_every_block_topic(run_log):
    summary = _read_with_node(run_log)
    messages, samples, _, _ = _read_with_python(run_log)
    block_topics = {topic for topic in messages if topic.endswith("/block")}
    for axis in "xy":  # each logged signal, the derived error, and the internal signals
        assert {f"/{axis}/{name}/block" for name in ("command", "position", "reference", "error", "internal")} \
            <= block_topics
    for topic in block_topics:
        assert samples[topic] == N, topic
        assert summary["topics"][topic]["samples"] == N, topic
        assert summary["topics"][topic]["messages"] == BLOCK_MESSAGES, topic


def test_both_readers_agree_on_topics_metadata_and_attachments(run_log):
    summary = _read_with_node(run_log)
    messages, _, metadata, attachments = _read_with_python(run_log)
    assert summary["complete"] is True
    assert {topic: entry["messages"] for topic, entry in summary["topics"].items()} == dict(messages)
    assert messages["/x/position"] == N  # one message per sample on the plain topics, too
    assert summary["metadata"] == metadata == ["run"]
    assert summary["attachments"] == attachments == ["model/sandwich.json"]


def test_a_truncated_log_is_read_up_to_its_last_whole_chunk(run_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = run_log.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # as a writer killed mid-run leaves it (no summary, no footer)
    summary = _read_with_node(cut)
    assert summary["complete"] is False
    assert summary["metadata"] == ["run"]
    counts = [entry.get("samples", 0) for topic, entry in summary["topics"].items() if topic.endswith("/block")]
    assert counts and all(0 <= count <= N for count in counts)
