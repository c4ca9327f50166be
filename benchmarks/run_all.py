"""Run every benchmark script in benchmarks/ and collect their markdown into docs/benchmarks.md.

    python benchmarks/run_all.py                 # what `make bench` runs
    python benchmarks/run_all.py --only deform render --output /tmp/bench.md

Each script (``benchmarks/*.py`` except this one and the ``_`` helpers) runs in its own process
with the same Python; its stdout is markdown (tables with the ratios against the peer measured
in the same run).  The page starts with the machine (CPU model, cores, RAM, Python and library
versions, GL renderer) and the date.  A script that fails or runs past ``--timeout`` is listed
with the end of its error output; the others still run.  Timings are never asserted.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run from a checkout without `pip install -e .`
    sys.path.insert(0, str(ROOT))

from mimika._atomic import atomic_open  # noqa: E402

__all__ = ["scripts", "machine", "main"]

_LIBS = ("numpy", "scipy", "trimesh", "moderngl", "usd-core", "OpenEXR", "ezc3d", "Pillow", "matplotlib")


def scripts(folder: Path = ROOT / "benchmarks") -> list[Path]:
    """The benchmark scripts, in name order (not ``_*.py`` helpers, not this file)."""
    me = Path(__file__).resolve()
    return [p for p in sorted(folder.glob("*.py")) if not p.name.startswith("_") and p.resolve() != me]


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ram() -> str:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return f"{int(line.split()[1]) / 1024 / 1024:.1f} GiB"
    except OSError:
        pass
    return "unknown"


def _gl_renderer() -> str:
    """The GL renderer, asked in a child process (no GL state in this one)."""
    code = ("from mimika.render import create_context\nc = create_context()\n"
            "print(c.info['GL_RENDERER'] + ' / ' + c.info['GL_VERSION'])")
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return "unknown (timed out)"
    return r.stdout.strip() or f"unavailable ({(r.stderr.strip().splitlines() or ['?'])[-1]})"


def machine() -> list[str]:
    """Markdown lines: date, CPU, cores, RAM, OS, Python, library versions, GL renderer."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    libs = []
    for name in _LIBS:
        try:
            libs.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            libs.append(f"{name} (not installed)")
    return [
        f"- Date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}",
        f"- CPU: {_cpu()}, {cores} cores available to the run ({os.cpu_count()} in the machine)",
        f"- RAM: {_ram()}",
        f"- OS: {platform.system()} {platform.release()} ({platform.machine()})",
        f"- Python {platform.python_version()} ({sys.executable})",
        f"- Libraries: {', '.join(libs)}",
        f"- GL renderer: {_gl_renderer()}",
    ]


def _run(script: Path, timeout: float) -> tuple[str, float, str]:
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        return out, time.perf_counter() - t0, f"timed out after {timeout:g} s"
    status = "" if r.returncode == 0 else f"failed with status {r.returncode}: " + " / ".join(
        r.stderr.strip().splitlines()[-3:])
    return r.stdout, time.perf_counter() - t0, status


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", default=str(ROOT / "docs" / "benchmarks.md"), help="the page to write")
    ap.add_argument("--only", nargs="*", help="script names (without .py) to run; default all")
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per script (default 1800)")
    args = ap.parse_args(argv)
    todo = scripts()
    if args.only:
        known = {p.stem: p for p in todo}
        bad = [n for n in args.only if n not in known]
        if bad:
            ap.error(f"expected benchmark names from {sorted(known)}, got {bad}")
        todo = [known[n] for n in args.only]
    parts = ["# Benchmarks", "",
             "Written by `make bench` (`benchmarks/run_all.py`). Every table compares mimika with a peer "
             "measured in the same run on the same machine; ratios are in the tables.", "",
             "## Machine", "", *machine(), ""]
    summary = []
    for s in todo:
        sys.stderr.write(f"bench: {s.name} ...\n")
        sys.stderr.flush()
        out, dt, status = _run(s, args.timeout)
        summary.append((s.name, dt, status or "ok"))
        parts += [f"## {s.stem}", "", f"`benchmarks/{s.name}`, {dt:.1f} s wall.", ""]
        if status:
            parts += [f"**{status}**", ""]
        parts += [out.strip(), ""]
        sys.stderr.write(f"bench: {s.name} {status or 'ok'} ({dt:.1f} s)\n")
    parts[parts.index("## Machine"):parts.index("## Machine")] = [
        "| script | wall s | status |", "|---|---|---|",
        *[f"| {n} | {dt:.1f} | {st} |" for n, dt, st in summary], ""]
    with atomic_open(args.output, "w", encoding="utf-8") as fh:
        fh.write("\n".join(parts).rstrip() + "\n")
    print(f"wrote {args.output}")
    return 1 if any(st != "ok" for _, _, st in summary) else 0


if __name__ == "__main__":
    sys.exit(main())
