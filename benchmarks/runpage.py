"""``piezolab bench runpage``: how long the console's run page of a 300,000-sample XY run takes to
show its plots (issue 14: at most 1 s).

A stack (``piezolab up`` on free ports), one co-located PID tracking run on x and y of the XT
reference made 300,000 samples long (10 s at 30 kHz), then the run page opened in headless
chromium (Debian's, as tests/browser) ``LOADS`` times: from the navigation to the moment every
plot of the page has drawn the finished record (each ``.plot`` has ``data-points`` > 0 and the
run view has fetched the record, ``#run-plots[data-mode]``): the page's own ``run-plots``
performance mark, set right after the last plot's ``setData`` (the driver's polling sees it
later, ``seen_by_the_test_driver_s``, by its own latency under load). Beside it, the two ``/api/runs/{id}/data`` requests the page makes (envelope for the
time plots, along the path for the XY plot), and the read of the MCAP log itself, which a
page waited for before the run's columns were saved beside the log.

Fields (a contract): ``samples``, ``page_plots_s`` (every load), ``page_plots_median_s``,
``seen_by_the_test_driver_s``, ``data_envelope_s``, ``data_path_s``, ``log_read_s``, ``target_s``, ``page_marks_s`` (per load: the run
view's performance marks run-page, run-state, run-data, run-plots, seconds after the navigation).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.runs import _request, _wait
from stack.launch import free_port, start_service, stop_process
from runlog.read import read_run
from stack.settings import Settings

SAMPLES = 300_000
LOADS = 5
TARGET_S = 1.0
CHROMIUM = "/usr/bin/chromium"
GAINS = {"kp": 0.39, "ki": 0.12, "kd": 0.31}  # a PID that follows the reference; the plots are what is measured


def _spec() -> dict:
    reference = {"type": "xt_reference", "params": {"n_samples": SAMPLES, "beta": 2e-5}}
    return {"kind": "tracking", "stage": "xt1", "name": "bench runpage", "axes": {
        axis: {"controller": {"type": "pid", **GAINS},
               "reference": {**reference, "params": {**reference["params"], **({"shift": 79} if axis == "y" else {})}},
               "initial_offset_um": 0.0} for axis in ("x", "y")}}


def _timed(base: str, path: str) -> float:
    start = time.perf_counter()
    _request(base, "GET", path)
    return time.perf_counter() - start


def run(settings: Settings) -> dict:
    from playwright.sync_api import sync_playwright

    stack_settings = Settings(data_dir=Path(tempfile.mkdtemp(prefix="piezolab-bench-runpage-")), zenoh_port=free_port(),
                              http_port=free_port(), viser_port=free_port(), extra_stages=[], seed=settings.seed)
    base = f"http://127.0.0.1:{stack_settings.http_port}"
    stack = start_service("up", stack_settings, ready_line="piezolab is up", timeout_s=300)
    try:
        tracked = _wait(base, _request(base, "POST", "/api/runs", _spec())["id"])
        assert tracked["status"] == "succeeded", tracked["reason"]
        run_id = tracked["id"]
        loads, marks = [], []
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                                 args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
            try:
                for _ in range(LOADS):
                    page = browser.new_page(viewport={"width": 1400, "height": 1000})
                    page.goto(f"{base}/#/runs/{run_id}")
                    page.wait_for_function(
                        "() => document.querySelector('#run-plots[data-mode]') && "
                        "[...document.querySelectorAll('#run-plots .plot')].length >= 6 && "
                        "[...document.querySelectorAll('#run-plots .plot')].every(p => Number(p.dataset.points) > 0)",
                        timeout=120_000, polling="raf")
                    loads.append(page.evaluate("performance.now()") / 1000.0)
                    marks.append(page.evaluate(
                        "() => Object.fromEntries([...performance.getEntriesByType('mark').map(m => [m.name, m.startTime / 1000]),"
                        " ...performance.getEntriesByType('resource').filter(r => r.name.includes('/api/'))"
                        ".map(r => [r.name.split('/api/')[1].split('?')[0] + (r.name.includes('decimate=path') ? ' path' : ''),"
                        " [r.startTime / 1000, r.responseStart / 1000, r.responseEnd / 1000]])])"))
                    page.close()
            finally:
                browser.close()
        data = f"/api/runs/{run_id}/data"
        # The page's two requests, as it makes them (run.ts: the columns its plots draw).
        time_columns = ",".join(f"{axis}.{signal}" for signal in ("measured", "reference", "command", "error")
                                for axis in ("x", "y"))
        envelope_s = _timed(base, f"{data}?max_points=4000&decimate=envelope&columns={time_columns}")
        path_s = _timed(base, f"{data}?max_points=20000&decimate=path&columns=x.measured,y.measured,x.reference,y.reference")
        log_path = Path(stack_settings.data_dir) / "runs" / f"{run_id}.mcap"
        start = time.perf_counter()
        read_run(log_path)
        log_read_s = time.perf_counter() - start
    finally:
        stop_process(stack, timeout_s=30)
    drawn = [m["run-plots"] for m in marks]
    return {"samples": tracked["samples"], "page_plots_s": [round(s, 3) for s in drawn],
            "page_plots_median_s": round(statistics.median(drawn), 3),
            "seen_by_the_test_driver_s": [round(s, 3) for s in loads], "data_envelope_s": round(envelope_s, 3),
            "data_path_s": round(path_s, 3), "log_read_s": round(log_read_s, 2), "target_s": TARGET_S,
            # Per load, when (s after navigation) the run view started, had the run, had the record, had drawn it.
            "page_marks_s": [{name: (round(t, 3) if isinstance(t, float) else [round(v, 3) for v in t])
                              for name, t in m.items()} for m in marks]}


def table(result: dict) -> str:
    return "\n".join([
        f"run page of {result['samples']} samples (x and y): plots drawn after {result['page_plots_median_s']:.3f} s "
        f"(median of {len(result['page_plots_s'])} loads: {result['page_plots_s']}), target ≤ {result['target_s']} s",
        f"  /data envelope (time plots)  {result['data_envelope_s']:.3f} s",
        f"  /data path (XY plot)         {result['data_path_s']:.3f} s",
        f"  reading the MCAP log itself  {result['log_read_s']:.2f} s (what the page waited for before)",
        f"  marks of the median load     {sorted(result['page_marks_s'], key=lambda m: m.get('run-plots', 0))[len(result['page_marks_s']) // 2]}",
    ])
