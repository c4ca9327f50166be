"""JUnit XML reports, the test-result format CI servers show (Jenkins, GitLab, GitHub Actions
reporters, Azure Pipelines, TeamCity): ``mimika diff --junit`` writes a test case per frame,
``mimika run --junit`` one per unit.

One ``<testsuites>`` (``tests``, ``failures``, ``errors``, ``time``: the attributes Jenkins'
junit-10.xsd allows there) holding one ``<testsuite>`` with ``tests``, ``failures``, ``errors``,
``skipped`` and ``time``, its ``<properties>`` (the tolerances the verdict used), then one
``<testcase name=... classname=...>`` per case; a failing case holds ``<failure message=...
type=...>`` with the case's details as its text, a case that could not run ``<error ...>``. The
layout is the one pytest's ``--junitxml`` writes (its ``xunit2`` family), which these servers
read. Written atomically, UTF-8; characters XML 1.0 cannot hold are replaced by ``?``.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from mimika._atomic import atomic_path

__all__ = ["Case", "write_junit"]

#: Characters XML 1.0 cannot hold, even escaped (C0 controls other than tab, LF, CR; surrogates).
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


@dataclass(frozen=True, slots=True)
class Case:
    """One test case: ``name`` (``frame 12``, a unit's name), ``classname`` (what it belongs to:
    the compared sequence, the job), ``failure`` the one-line message of a failing case (None:
    passed), ``error`` that of a case that could not run, ``details`` the text inside the
    failure or error element (or the case's ``system-out`` when it passed), ``time`` seconds."""

    name: str
    classname: str
    failure: str | None = None
    error: str | None = None
    details: str = ""
    time: float = 0.0


def _text(s: object) -> str:
    return _NOT_XML.sub("?", str(s))


def write_junit(path: str | os.PathLike, suite: str, cases: Iterable[Case], *,
                properties: Mapping[str, object] | None = None, time: float = 0.0,
                failure_type: str = "mimika.diff") -> Path:
    """Write ``cases`` as the JUnit XML test suite ``suite`` to ``path`` (atomically); returns the path.

    ``properties`` name the settings of the run (None values are left out); ``time`` is the
    suite's seconds; ``failure_type`` the ``type`` of each failure and error element.
    """
    cases = list(cases)
    n_fail = sum(c.failure is not None and c.error is None for c in cases)
    n_err = sum(c.error is not None for c in cases)
    # <testsuites> has no skipped (Jenkins' junit-10.xsd: name, time, tests, failures, disabled, errors)
    root = ET.Element("testsuites", name=_text(suite), tests=str(len(cases)), failures=str(n_fail),
                      errors=str(n_err), time=f"{time:.3f}")
    ts = ET.SubElement(root, "testsuite", name=_text(suite), tests=str(len(cases)), failures=str(n_fail),
                       errors=str(n_err), skipped="0", time=f"{time:.3f}",
                       timestamp=datetime.now(timezone.utc).replace(microsecond=0).isoformat())
    props = {k: v for k, v in (properties or {}).items() if v is not None}
    if props:
        pe = ET.SubElement(ts, "properties")
        for k, v in props.items():
            ET.SubElement(pe, "property", name=_text(k), value=_text(v))
    for c in cases:
        tc = ET.SubElement(ts, "testcase", name=_text(c.name), classname=_text(c.classname), time=f"{c.time:.3f}")
        if c.error is not None:
            ET.SubElement(tc, "error", message=_text(c.error), type=failure_type).text = _text(c.details or c.error)
        elif c.failure is not None:
            ET.SubElement(tc, "failure", message=_text(c.failure), type=failure_type).text = _text(c.details or c.failure)
        elif c.details:
            ET.SubElement(tc, "system-out").text = _text(c.details)
    ET.indent(root)
    target = Path(path)
    with atomic_path(target) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    return target
