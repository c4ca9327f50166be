"""``mimika run JOB.toml``: batches of (take x target) units, resumable, with a report.

    mimika run samples/demo.toml --output demo-out
    mimika run jobs/week12.toml --jobs 4        # rerun: only what is missing or stale
    mimika run jobs/week12.toml --force         # redo everything
    mimika run jobs/week12.toml --list          # the units, and which are up to date
    mimika run jobs/week12.toml --only 'Jaw_*'  # some units (a render farm's task)

Exit status 0 when every unit succeeded, 1 when some failed (the count is printed), 2 for a
bad job file (one line, nothing written).  See docs/jobs.md for the job-file schema.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mimika._atomic import check_not_input
from mimika._junit import Case, write_junit
from mimika.cli.common import Progress
from mimika.errors import JobError, OutputError
from mimika.job.report import REPORT_HTML, REPORT_MD, write_report
from mimika.job.runner import default_jobs, run_job, select_units
from mimika.job.spec import job_input_files, job_units, load_job
from mimika.job.unit import up_to_date

__all__ = ["register", "run"]


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a number of processes >= 1, got {text!r}")
    return n


def register(sub) -> None:
    p = sub.add_parser("run", help="run a job file: retarget, rig, render and export batches of takes (resumable)",
                       description="Run the (take x target) units of a TOML job file in parallel processes. "
                       "Reruns redo only what is missing or stale (see docs/jobs.md).")
    p.add_argument("job", help="the job file (.toml)")
    p.add_argument("--jobs", "-j", type=_positive, default=None,
                   help=f"units processed at the same time (default: the core count, {default_jobs()} here)")
    p.add_argument("--force", action="store_true", help="redo every output, even those the manifests say are fresh")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no per-unit lines for units that succeed")
    p.add_argument("--output", "-o", metavar="DIR", help="output folder (default: the job file's job.output)")
    p.add_argument("--only", action="append", metavar="PATTERN",
                   help="run only the units whose names (<take>_<target>) match this shell pattern, e.g. 'Jaw_*' "
                        "(repeatable): one render-farm task per unit; the report still covers every unit")
    p.add_argument("--junit", metavar="XML",
                   help="write a JUnit XML report here, a test case per unit run (a failed unit as a failure, with its "
                        "error; notes as its output), for a CI server's test view")
    p.add_argument("--list", action="store_true",
                   help="print the units (those --only picks) and whether each is up to date, then stop; writes nothing")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.list and (args.junit or args.force or args.jobs is not None):  # --list runs nothing: these would be ignored
        dropped = "--junit" if args.junit else "--force" if args.force else "--jobs"
        args.junit = None  # --list writes nothing, not even the error's JUnit report
        raise JobError(f"--list prints the units and runs none; drop {dropped}")
    job = load_job(args.job, output=args.output)  # JobError/OutputError -> exit 2, nothing written
    units = job_units(job) if args.only is None else select_units(job, args.only)
    n_units = len(units)
    if args.list:
        width = max(len(u.name) for u in units)
        for u in units:
            print(f"{u.name:<{width}}  {'up to date' if up_to_date(u) else 'to do'}")
        return 0
    if args.junit:
        check_not_input(args.junit, job_input_files(job))
        if job.report and Path(args.junit).resolve() in {(job.output / n).resolve() for n in (REPORT_MD, REPORT_HTML)}:
            raise OutputError(f"--junit must be a file of its own, got {args.junit!r}, the job's report")
    bar = Progress(0, f"mimika run {job.name}", quiet=args.quiet)
    bar.total = 0

    def clear():
        if bar.enabled:
            bar.stream.write("\r\033[K")

    def on_total(n: int) -> None:
        bar.total += n

    def on_unit(r) -> None:
        clear()
        if not r.ok:
            sys.stderr.write(f"mimika run: unit {r.name} failed: {r.error}\n")
        elif not args.quiet:
            if r.skipped:
                print(f"{r.name}: up to date", flush=True)
            else:
                extra = f", {len(r.kept)} kept" if r.kept else ""
                extra += f", {len(r.removed)} stale removed" if r.removed else ""
                print(f"{r.name}: ok, {_outputs(len(r.written))} written{extra} ({r.seconds:.1f} s)", flush=True)
                for n in r.notes:
                    print(f"{r.name}: note: {n}", flush=True)
        if bar.done:
            bar.update(0)

    result = run_job(job, jobs=args.jobs, force=args.force, on_total=on_total, on_step=bar.update, on_unit=on_unit,
                     only=args.only)
    bar.close()
    if result.removed_temporaries and not args.quiet:
        print(f"removed {len(result.removed_temporaries)} temporary file(s) left by an interrupted run")
    if job.report:
        md, page = write_report(job, {u.name: u for u in result.units})
    failed = result.failed
    if args.junit:
        _write_junit(args.junit, job, result)
    if not args.quiet:
        print(f"outputs in {job.output}" + (f"; report {md.name} and {page.name}" if job.report else ""))
    if failed:
        sys.stderr.write(f"mimika run: {len(failed)} of {n_units} units failed\n")
        return 1
    return 0


def _outputs(n: int) -> str:
    """``1 output`` or ``N outputs``."""
    return f"{n} output" if n == 1 else f"{n} outputs"


def _write_junit(path, job, result) -> None:
    """A test case per unit that ran: failed units as failures; notes and outputs as the text."""
    cases = []
    for r in result.units:
        done = ("up to date" if r.skipped else f"{_outputs(len(r.written))} written, {len(r.kept)} kept")
        text = "\n".join([done, *(f"note: {n}" for n in r.notes)])
        cases.append(Case(r.name, f"mimika.run.{job.name.replace('.', '_')}", failure=None if r.ok else r.error,
                          details=text if r.ok else f"{r.error}\n{text}", time=r.seconds))
    write_junit(path, f"mimika run {job.name}", cases, time=result.seconds,
                properties={"job": str(job.source), "output": str(job.output)}, failure_type="mimika.run")
