"""Run a job's units in parallel, one process per unit, with failure isolation.

Each unit runs in a fresh process of a ``spawn`` multiprocessing context (EGL/GL state is never
forked), at most ``jobs`` at a time.  A unit that raises, or whose process dies, is reported
(one line, its error) and the others go on.  Workers die with the parent (Linux
``PR_SET_PDEATHSIG``, plus a watchdog on the parent id), so a killed run leaves no process
writing behind it; its temporary files are removed at the start of the next run.
"""

from __future__ import annotations

import ctypes
import fnmatch
import multiprocessing as mp
import os
import queue
import signal
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mimika._atomic import check_output_path
from mimika.engine._checks import check_whole
from mimika.errors import JobError, MimikaError
from mimika.job.manifest import remove_stale_temporaries
from mimika.job.spec import JobSpec, Unit, check_job_inputs, job_units
from mimika.job.unit import UnitResult, run_unit, up_to_date

__all__ = ["JobResult", "run_job", "default_jobs", "select_units"]


@dataclass(frozen=True, slots=True)
class JobResult:
    """Results of every unit, in the job's unit order, and the stale temporaries removed."""

    units: tuple[UnitResult, ...]
    removed_temporaries: tuple[Path, ...]
    seconds: float

    @property
    def failed(self) -> tuple[UnitResult, ...]:
        return tuple(u for u in self.units if not u.ok)


def select_units(job: JobSpec, patterns: Sequence[str]) -> tuple[Unit, ...]:
    """The units of ``job`` whose names match any of the shell ``patterns`` (fnmatch, case
    sensitive), in the job's order; a pattern that matches none is a JobError naming the units."""
    if isinstance(patterns, (str, bytes)):  # iterated, a string is its characters: --only J, a, w, *
        raise JobError(f"only must be a sequence of unit name patterns, got the string {patterns!r} (give [{patterns!r}])")
    units = job_units(job)
    names = [u.name for u in units]
    for pat in patterns:
        if not fnmatch.filter(names, pat):
            raise JobError(f"--only {pat}: expected a pattern that matches a unit of the job ({', '.join(names)}), got no match")
    return tuple(u for u in units if any(fnmatch.fnmatchcase(u.name, pat) for pat in patterns))


def default_jobs() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _die_with_parent(parent: int) -> None:
    try:  # Linux: the kernel kills us when the parent dies
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(1)

    def watch():
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _error_line(exc: BaseException) -> str:
    if isinstance(exc, MimikaError):
        return str(exc)
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    return f"{type(exc).__name__}: {exc}"


def _child(unit: Unit, force: bool, q, parent: int) -> None:
    """Entry point of a unit's process: run it, send progress and the result on ``q``."""
    _die_with_parent(parent)
    t0 = time.perf_counter()

    def progress(kind: str, n: int) -> None:
        q.put((unit.name, kind, n))

    try:
        res = run_unit(unit, force=force, progress=progress)
    except (Exception, KeyboardInterrupt) as exc:  # every failure becomes the unit's one error line
        detail = "" if isinstance(exc, MimikaError) else traceback.format_exc(limit=-3)
        res = UnitResult(unit.name, False, _error_line(exc), seconds=time.perf_counter() - t0,
                         notes=(detail,) if detail else ())
    q.put((unit.name, "result", res.as_dict()))


def run_job(
    job: JobSpec,
    *,
    jobs: int | None = None,
    force: bool = False,
    on_total: Callable[[int], None] | None = None,
    on_step: Callable[[int], None] | None = None,
    on_unit: Callable[[UnitResult], None] | None = None,
    only: Sequence[str] | None = None,
) -> JobResult:
    """Run every unit of ``job`` that is not up to date; write nothing outside ``job.output``.

    Parameters
    ----------
    job : JobSpec
        A validated job (:func:`~mimika.job.spec.load_job`).
    jobs : int >= 1, optional
        Units run at the same time (default: the core count). A fraction or a string is refused.
    force : bool
        Redo every output even where the manifest says it is fresh.
    on_total, on_step : callable(int), optional
        Progress: the number of steps grew by n / n steps finished (frames and outputs).
    on_unit : callable(UnitResult), optional
        Called in the parent as each unit finishes (or is found up to date).
    only : sequence of str, optional
        Run only the units whose names match one of these shell patterns (``Jaw_*``,
        ``*_lps``; :func:`select_units`), as a render farm's task does. Temporary files that a
        killed run left are then kept, since another process may be writing them; a run of
        every unit removes them. A bare string is refused (it is not one pattern per character).

    Returns
    -------
    JobResult
    """
    if getattr(mp.current_process(), "_inheriting", False):  # set by multiprocessing while a spawned child prepares
        # a spawned worker is importing the calling script, whose top level calls run_job again
        raise JobError("run_job was called while a job worker imported the calling script: "
                       "put the call under `if __name__ == \"__main__\":` (docs/jobs.md)")
    t0 = time.perf_counter()
    n_jobs = default_jobs() if jobs is None else check_whole(jobs, name="jobs (units at the same time)", minimum=1,
                                                               error=JobError)
    check_job_inputs(job)  # load_job did it too; a JobSpec made by parse_job has not been
    units = job_units(job) if only is None else select_units(job, only)
    if job.output.exists() and not job.output.is_dir():
        raise JobError(f"the output folder must be a folder, got the file {str(job.output)!r}")
    check_output_path(job.output / "manifest.json")  # no file in the way of the folder either
    job.output.mkdir(parents=True, exist_ok=True)
    removed = remove_stale_temporaries(job.output) if only is None else []
    results: dict[str, UnitResult] = {}
    pending: list[Unit] = []
    for u in units:
        if not force and up_to_date(u):
            results[u.name] = UnitResult(u.name, True, skipped=True)
            if on_unit:
                on_unit(results[u.name])
        else:
            pending.append(u)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    running: dict[str, mp.Process] = {}
    todo = list(pending)
    started: dict[str, float] = {}
    try:
        while todo or running:
            while todo and len(running) < n_jobs:
                u = todo.pop(0)
                p = ctx.Process(target=_child, args=(u, force, q, os.getpid()), name=f"mimika-unit-{u.name}", daemon=True)
                p.start()
                running[u.name] = p
                started[u.name] = time.perf_counter()
            try:
                name, kind, payload = q.get(timeout=0.2)
            except queue.Empty:
                for name, p in list(running.items()):  # a process that died without a result
                    if not p.is_alive() and name not in results:
                        p.join(0.5)
                        _drain(q, results, on_total, on_step, on_unit, running)
                        if name not in results:
                            code = p.exitcode
                            why = f"signal {-code}" if code is not None and code < 0 else f"status {code}"
                            results[name] = UnitResult(name, False, f"its process died ({why}) before finishing",
                                                       seconds=time.perf_counter() - started[name])
                            if on_unit:
                                on_unit(results[name])
                        running.pop(name, None)
                continue
            _handle(name, kind, payload, results, on_total, on_step, on_unit, running)
    except BaseException:  # interrupted (Ctrl-C, SIGTERM) or broken: no orphan workers
        for p in running.values():
            p.kill()
        for p in running.values():
            p.join(5)
        if only is None:  # the temporaries the killed workers were writing (under --only, kept as at the start)
            remove_stale_temporaries(job.output)
        raise
    finally:
        for p in running.values():
            p.join(5)
        q.close()
    ordered = tuple(results[u.name] for u in units)
    return JobResult(ordered, tuple(removed), time.perf_counter() - t0)


def _handle(name, kind, payload, results, on_total, on_step, on_unit, running) -> None:
    if kind == "total":
        if on_total:
            on_total(payload)
    elif kind == "step":
        if on_step:
            on_step(payload)
    elif kind == "result":
        d = dict(payload)
        for k in ("written", "kept", "removed", "notes"):
            d[k] = tuple(d[k])
        results[name] = UnitResult(**d)
        p = running.pop(name, None)
        if p is not None:
            p.join()
        if on_unit:
            on_unit(results[name])


def _drain(q, results, on_total, on_step, on_unit, running) -> None:
    while True:
        try:
            name, kind, payload = q.get_nowait()
        except queue.Empty:
            return
        _handle(name, kind, payload, results, on_total, on_step, on_unit, running)

