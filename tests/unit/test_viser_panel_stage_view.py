"""The live 3D view of the XY stage: trajectories kept evenly decimated, and the scene a viser
client receives as run events come in (a real viser server, read over its websocket protocol)."""

import numpy as np
import pytest
import viser

from viser_client import HeadlessViserClient
from backend.panels.stage_view import (PLATFORM_SIZE, TRACE_HEIGHT, UM_PER_SCENE_UNIT, StageView, TrajectoryTrace,
                                       xy_columns)
from stack.launch import free_port


def test_a_trace_keeps_every_point_until_full():
    trace = TrajectoryTrace(max_points=10)
    trace.extend([0.0, 1.0, 2.0], [5.0, 6.0, 7.0])
    trace.extend([3.0], [8.0])
    assert trace.points.tolist() == [[0.0, 5.0], [1.0, 6.0], [2.0, 7.0], [3.0, 8.0]]
    assert trace.stride == 1


@pytest.mark.parametrize("chunk", [1, 7, 64, 1000])
def test_a_full_trace_is_the_run_decimated_evenly_from_its_start_whatever_the_chunks(chunk):
    trace = TrajectoryTrace(max_points=100)
    x = np.arange(1000.0)
    for start in range(0, len(x), chunk):
        trace.extend(x[start:start + chunk], -x[start:start + chunk])
    assert len(trace.points) <= 100
    assert trace.stride == 16  # 1000 samples / 16 = 63 points: the first stride that fits
    assert trace.points[:, 0].tolist() == x[::16].tolist()
    assert trace.points[:, 1].tolist() == (-x[::16]).tolist()


def test_a_trace_needs_room_for_a_line():
    with pytest.raises(ValueError, match="max_points = 1"):
        TrajectoryTrace(max_points=1)


def test_segments_join_consecutive_points_in_scene_units():
    trace = TrajectoryTrace()
    trace.extend([0.0, 10.0, 30.0], [0.0, 0.0, 20.0])
    segments = trace.segments(height=0.5)
    assert segments.shape == (2, 2, 3)
    assert segments[1].tolist() == [[1.0, 0.0, 0.5], [3.0, 2.0, 0.5]]


def test_a_single_axis_run_reads_the_other_axis_as_zero():
    x, y = xy_columns({"x.measured": [1.0, 2.0], "x.command": [0.5, 0.6]}, "measured")
    assert x.tolist() == [1.0, 2.0] and y.tolist() == [0.0, 0.0]
    x, y = xy_columns({"y.reference": [3.0]}, "reference")
    assert x.tolist() == [0.0] and y.tolist() == [3.0]
    assert xy_columns({"x.command": [0.5]}, "measured") is None


@pytest.fixture
def viewed():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    view = StageView(server, min_render_interval_s=0.0)  # draw every event, so the test sees each one
    client = HeadlessViserClient(f"http://127.0.0.1:{server.get_port()}")
    try:
        client.wait_for(lambda c: "/stage/platform" in c.scene, what="platform")
        yield view, client
    finally:
        client.close()
        server.stop()


def _samples(run_id, k0, x, y=None, reference=None):
    columns = {"x.measured": list(x), "x.command": [1.0] * len(x)}
    if y is not None:
        columns["y.measured"] = list(y)
    if reference is not None:
        columns["x.reference"] = list(reference)
    return {"type": "samples", "run_id": run_id, "k0": k0, "decimation": 1, "fs": 30000.0, "columns": columns}


def _segments(client, name):
    return np.asarray(client.scene[name]["props"]["points"]).reshape(-1, 2, 3)


def test_the_platform_follows_the_measured_position_and_the_lines_grow(viewed):
    view, client = viewed
    run = {"id": "run-a", "kind": "tracking", "stage": "xt1", "status": "running"}
    view.handle_event({"type": "state", "run": run})
    view.handle_event(_samples("run-a", 0, [10.0, 12.0, 14.0], y=[20.0, 21.0, 22.0], reference=[10.0, 11.0, 12.0]))
    expected = (14.0 / UM_PER_SCENE_UNIT, 22.0 / UM_PER_SCENE_UNIT, PLATFORM_SIZE[2] / 2)
    position = client.wait_for(lambda c: c.scene["/stage/platform"]["position"] == pytest.approx(expected)
                               and c.scene["/stage/platform"]["position"], what="platform at the last sample")
    assert position == pytest.approx(expected)
    measured = _segments(client, "/stage/measured")
    assert measured.shape == (2, 2, 3)
    assert measured[-1, 1].tolist() == pytest.approx([1.4, 2.2, TRACE_HEIGHT])
    reference = _segments(client, "/stage/reference")
    assert reference[:, :, 1].max() == 0.0  # no y.reference column: the reference runs along X

    view.handle_event(_samples("run-a", 3, [16.0], y=[23.0]))
    client.wait_for(lambda c: _segments(c, "/stage/measured").shape == (3, 2, 3), what="a third segment")
    view.handle_event({"type": "state", "run": {**run, "status": "succeeded"}})
    caption = client.wait_for(lambda c: next((e["props"]["_markdown"] for e in c.elements("GuiMarkdownMessage")
                                              if "succeeded" in e["props"]["_markdown"]), None), what="caption")
    assert "run-a" in caption and "tracking on xt1" in caption


def test_a_new_run_starts_fresh_lines(viewed):
    view, client = viewed
    view.handle_event(_samples("run-a", 0, [1.0, 2.0, 3.0, 4.0]))
    client.wait_for(lambda c: _segments(c, "/stage/measured").shape == (3, 2, 3), what="run-a's line")
    view.handle_event({"type": "state", "run": {"id": "run-b", "kind": "identification", "stage": "xt1",
                                                "status": "running"}})
    view.handle_event(_samples("run-b", 0, [40.0, 41.0]))
    client.wait_for(lambda c: _segments(c, "/stage/measured").shape == (1, 2, 3)
                    and _segments(c, "/stage/measured")[0, 0, 0] == pytest.approx(4.0), what="run-b's line alone")
    assert client.scene["/stage/platform"]["position"][0] == pytest.approx(4.1)


def test_events_of_other_runs_states_do_not_move_the_view(viewed):
    view, client = viewed
    view.handle_event(_samples("run-a", 0, [5.0, 6.0]))
    client.wait_for(lambda c: c.scene["/stage/platform"]["position"] is not None, what="first position")
    view.handle_event({"type": "state", "run": {"id": "run-z", "kind": "tracking", "stage": "xt9", "status": "queued"}})
    view.handle_event({"type": "progress", "run_id": "run-z", "progress": 0.5, "message": "half"})
    view.handle_event(_samples("run-a", 2, [7.0]))
    client.wait_for(lambda c: _segments(c, "/stage/measured").shape == (2, 2, 3), what="run-a still followed")


def test_samples_the_throttle_held_back_are_drawn_at_the_next_progress_and_the_caption_shows_it():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    view = StageView(server, min_render_interval_s=1e9)  # nothing is drawn from samples alone after the first
    client = HeadlessViserClient(f"http://127.0.0.1:{server.get_port()}")
    try:
        view.handle_event({"type": "state", "run": {"id": "run-a", "kind": "identification", "stage": "xt1",
                                                    "status": "running"}})
        view.handle_event(_samples("run-a", 0, [1.0, 2.0, 3.0]))
        view.handle_event(_samples("run-a", 3, [4.0, 5.0]))
        client.wait_for(lambda c: "/stage/measured" in c.scene, what="the scene")
        assert view.measured_line.points.shape == (1, 2, 3)  # still the placeholder: held back
        view.handle_event({"type": "progress", "run_id": "run-a", "progress": 0.4, "message": "identifying"})
        client.wait_for(lambda c: _segments(c, "/stage/measured").shape == (4, 2, 3), what="the held-back samples")
        caption = client.wait_for(lambda c: next((e["props"]["_markdown"] for e in c.elements("GuiMarkdownMessage")
                                                  if "40 %" in e["props"]["_markdown"]), None), what="the progress")
        assert "(identifying)" in caption and "running" in caption
    finally:
        client.close()
        server.stop()
