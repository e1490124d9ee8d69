"""``piezolab bench NAME``: measured benchmarks, results as JSON under benchmarks/results/.

Each benchmark module exposes ``run(settings) -> dict`` and ``table(result) -> str``.
"""

from __future__ import annotations

import datetime
import importlib
import json
import os
import platform
from pathlib import Path

from stack.settings import Settings

BENCHMARKS = {"stage": "benchmarks.stage", "ident": "benchmarks.ident", "tracking": "benchmarks.tracking",
              "loop": "benchmarks.loop", "runs": "benchmarks.runs", "runpage": "benchmarks.runpage",
              "zoo": "benchmarks.zoo", "faults": "benchmarks.faults"}


def machine() -> str:
    """A short description of the machine the figures were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            cpu = next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()} {platform.release()}"


def run_benchmark(name: str, settings: Settings, out_dir: Path) -> dict:
    if name not in BENCHMARKS:
        raise SystemExit(f"piezolab bench: unknown benchmark {name!r}; known: {', '.join(sorted(BENCHMARKS))}")
    module = importlib.import_module(BENCHMARKS[name])
    result = module.run(settings)
    result["machine"] = machine()
    result["date"] = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(module.table(result))
    print(f"written to {out_dir / f'{name}.json'}")
    return result
