"""The console's pure functions, run by node on the TypeScript sources (frontend/tools/run-ts.mjs
bundles a module with the console's own esbuild and calls one export): tick labels that stay
true at every zoom, ordinals, the y range of an empty plot, decimation along an XY path."""

import json
import math
import shutil
import subprocess
from pathlib import Path

import pytest

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"


def call(module: str, name: str, *args):
    node = shutil.which("node")
    assert node, "node is not on PATH (the console build needs it too)"
    assert (FRONTEND / "node_modules" / "esbuild").is_dir(), "frontend/node_modules is missing: run `make setup`"
    done = subprocess.run([node, "tools/run-ts.mjs", module, name, "-"], cwd=FRONTEND, input=json.dumps(list(args)),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.mark.parametrize("splits", [
    [0.003, 0.0031, 0.0032, 0.0033],  # a zoom into 0.3 ms: uPlot's labels all read "0.003"
    [0.0031, 0.00315, 0.0032],
    [0.0, 0.25, 0.5, 0.75, 1.0],
    [10.0, 20.0, 30.0],
    [1.5e-5, 2.0e-5, 2.5e-5],
    [123456.0, 123456.5, 123457.0],
])
def test_tick_labels_tell_neighbouring_ticks_apart_and_round_trip(splits):
    labels = call("src/plots/ticks.ts", "tickLabels", splits)
    assert len(set(labels)) == len(splits), labels
    step = splits[1] - splits[0]
    for label, value in zip(labels, splits):
        assert math.isclose(float(label), value, rel_tol=0, abs_tol=step / 10), (label, value)


def test_ordinals_say_2nd_3rd_and_11th():
    got = [call("src/plots/ticks.ts", "ordinal", n) for n in (1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 101, 111, 112)]
    assert got == ["1st", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd", "101st", "111th", "112th"]
    assert call("src/plots/ticks.ts", "everyNth", 2) == "every 2nd sample"
    assert call("src/plots/ticks.ts", "everyNth", 1) == "every sample"


def test_an_empty_plot_is_not_drawn_over_0_to_100():
    assert call("src/plots/ticks.ts", "paddedRange", None, None) == [-1, 1]
    low, high = call("src/plots/ticks.ts", "paddedRange", 2.0, 2.0)
    assert low < 2.0 < high and high - low < 1.0
    low, high = call("src/plots/ticks.ts", "paddedRange", 0.0, 10.0)
    assert low == pytest.approx(-0.5) and high == pytest.approx(10.5)


def test_the_xy_path_is_decimated_along_the_path_not_by_strides():
    # Held at (10, 0) for 30000 samples (pre-positioning), then 25 fast turns in 10000 samples.
    # Every 20th sample (2000 points) spends 1500 of them standing still and cuts 3 µm chords.
    hold, fast, turns = 30_000, 10_000, 25
    phase = [0.0] * hold + [2 * math.pi * turns * i / fast for i in range(fast)]
    xs = [10 * math.cos(p) for p in phase]
    ys = [10 * math.sin(p) for p in phase]
    xs[100] = None  # a gap in the record
    path = call("src/plots/xypath.ts", "decimatePath", xs, ys, 2000)
    assert len(path["xs"]) <= 2000
    assert any(x is None for x in path["xs"])  # the gap is kept, as a break of the pen
    drawn = [(x, y) for x, y in zip(path["xs"], path["ys"]) if x is not None]
    assert all(abs(math.hypot(x, y) - 10) < 1e-9 for x, y in drawn)  # only points the path visited
    longest = max(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(drawn, drawn[1:]))
    strided = list(zip(xs[hold::20], ys[hold::20]))
    longest_stride = max(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(strided, strided[1:]))
    assert longest_stride > 3.0 and longest < longest_stride / 2.5
