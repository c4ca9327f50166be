"""Shared helpers of the benchmark scripts: timing, markdown tables with ratios, machine facts.

Benchmarks print markdown; ``make bench`` collects them into docs/benchmarks.md. They never
assert timings.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run from a checkout without `pip install -e .`
    sys.path.insert(0, str(ROOT))


__all__ = ["ROOT", "SAMPLES", "best_time", "markdown_table", "machine_info", "copy_bandwidth", "fmt"]

SAMPLES = ROOT / "samples"


def best_time(fn: Callable[[], object], *, repeat: int = 5, number: int = 1, budget_s: float = 10.0) -> float:
    """Best wall time (s) of one call of ``fn`` over ``repeat`` rounds of ``number`` calls.

    Stops early when ``budget_s`` is spent (at least one round always runs). One warm-up call
    runs first and is not counted.
    """
    fn()
    best = np.inf
    spent = 0.0
    for _ in range(max(int(repeat), 1)):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        dt = time.perf_counter() - t0
        best = min(best, dt / number)
        spent += dt
        if spent > budget_s:
            break
    return float(best)


def fmt(x, digits: int = 3) -> str:
    """A number for a table: NaN as '-', large values without exponent."""
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return f"{int(x):,}"
    x = float(x)
    if not np.isfinite(x):
        return "-"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]], *, digits: int = 3) -> str:
    """A markdown table; numbers formatted with :func:`fmt`."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(c, digits) for c in r) + " |")
    return "\n".join(lines)


def copy_bandwidth(n_bytes: int = 256 * 2**20) -> float:
    """Measured memory copy bandwidth, bytes/s: ``np.copyto`` of a large float32 array.

    Counts read + write (2 x size) per copy, the way a streaming kernel touches memory.
    """
    src = np.ones(n_bytes // 4, dtype=np.float32)
    dst = np.empty_like(src)
    t = best_time(lambda: np.copyto(dst, src), repeat=5)
    return 2.0 * src.nbytes / t


def machine_info() -> str:
    """One markdown line: CPU, cores available to this process, Python and numpy versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (f"Machine: {cpu}, {cores} cores available, Python {platform.python_version()}, "
            f"numpy {np.__version__}, {platform.system()} {platform.release()}")


