"""mimika.job: ``mimika run JOB.toml``, batches of (take x target) units over processes.

:mod:`~mimika.job.spec` validates job files, :mod:`~mimika.job.manifest` records what each unit
wrote (for resuming), :mod:`~mimika.job.unit` does one unit's work, :mod:`~mimika.job.runner`
runs the units in parallel and :mod:`~mimika.job.report` writes ``report.md`` / ``report.html``.
"""

from mimika.job.spec import JobSpec, Unit, job_units, load_job

__all__ = ["JobSpec", "Unit", "load_job", "job_units"]
