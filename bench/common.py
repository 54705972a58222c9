"""Shared helpers of the benchmarks: timing, peak memory, and the results format.

Every benchmark writes ``bench/results/<name>.json`` holding
``{"benchmark", "machine", "rows": [{"metric", "value", "unit", "target", "baseline", "ratio", "note"}]}``;
``bench/run_all.py`` runs them all and renders the Markdown table the README quotes.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import time
from contextlib import contextmanager
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def machine() -> str:
    """A one-line description of the machine the numbers come from."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}"


@contextmanager
def timer():
    """``with timer() as t: ...; t()`` gives the wall seconds of the block."""
    start = time.perf_counter()
    elapsed = [None]
    yield lambda: elapsed[0] if elapsed[0] is not None else time.perf_counter() - start
    elapsed[0] = time.perf_counter() - start


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def row(metric, value, unit="", *, target=None, baseline=None, note=""):
    ratio = None
    if baseline not in (None, 0) and value not in (None, 0):
        ratio = round(float(baseline) / float(value), 2)
    return {"metric": metric, "value": value, "unit": unit, "target": target, "baseline": baseline,
            "ratio": ratio, "note": note}


def write(name: str, rows: list[dict], **extra) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"benchmark": name, "machine": machine(), "rows": rows, **extra}, indent=2))
    print(json.dumps(rows, indent=2))
    return path
