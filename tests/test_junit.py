"""JUnit XML reports (``mimika._junit``): pytest's own layout, counts, escaping, atomic writes."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

from mimika._junit import Case, write_junit

#: The elements a JUnit reader knows (Jenkins' junit-10.xsd, which pytest's xunit2 follows).
JUNIT_TAGS = {"testsuites", "testsuite", "properties", "property", "testcase", "failure", "error", "skipped",
              "system-out", "system-err"}


def _pytest_junit(tmp_path) -> ET.Element:
    """What pytest itself writes with --junitxml (xunit2) for one passing and one failing test."""
    (tmp_path / "test_two.py").write_text("def test_ok():\n    pass\n\n\ndef test_bad():\n    assert 1 == 2\n")
    xml = tmp_path / "pytest.xml"
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "junit_family=xunit2",
                    f"--junitxml={xml}", str(tmp_path / "test_two.py")], capture_output=True, cwd=tmp_path, check=False)
    return ET.parse(xml).getroot()


def test_the_layout_is_pytests_and_the_counts_are_right(tmp_path):
    ours = write_junit(tmp_path / "r.xml", "mimika diff a b", [
        Case("frame 1", "mimika.diff.b", details="frame 1: max 0/255"),
        Case("frame 2", "mimika.diff.b", failure="frame 2: 1.2% over", details="a/f.0002.png against b/f.0002.png"),
        Case("Broken_lps", "mimika.run.small", error="Broken.c3d: not a C3D file", time=0.25),
    ], properties={"threshold": 2 / 255, "depth": None}, time=1.5)
    root = ET.parse(ours).getroot()
    ref = _pytest_junit(tmp_path)
    # the same nesting and, on each element pytest writes, at least pytest's attributes
    assert root.tag == ref.tag == "testsuites"
    for tag in ("testsuite", "testcase", "failure"):
        mine, theirs = root.find(f".//{tag}"), ref.find(f".//{tag}")
        assert set(theirs.attrib) - {"hostname"} <= set(mine.attrib), tag
    assert {e.tag for e in root.iter()} <= JUNIT_TAGS
    # and no attribute the schema lacks where it has the element: junit-10.xsd's <testsuites> has
    # no skipped (a validating reader, Jenkins' xunit plugin, rejects the file)
    assert set(root.attrib) <= {"name", "time", "tests", "failures", "disabled", "errors"}, root.attrib
    suite = root.find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors"), suite.get("skipped")) == ("3", "1", "1", "0")
    assert suite.get("time") == "1.500" and root.get("failures") == "1"
    assert [p.attrib for p in suite.iter("property")] == [{"name": "threshold", "value": str(2 / 255)}]  # None left out
    cases = suite.findall("testcase")
    assert [c.get("name") for c in cases] == ["frame 1", "frame 2", "Broken_lps"]
    assert cases[0].find("failure") is None and cases[0].find("system-out").text == "frame 1: max 0/255"
    fail = cases[1].find("failure")
    assert fail.get("message") == "frame 2: 1.2% over" and fail.text == "a/f.0002.png against b/f.0002.png"
    err = cases[2].find("error")
    assert err.get("message") == "Broken.c3d: not a C3D file" and cases[2].get("time") == "0.250"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # written by rename


def test_text_xml_cannot_hold_is_replaced_and_markup_is_escaped(tmp_path):
    msg = "label 'Chin\x00\x1b[31m' <b>&amp;</b> \ud800"
    root = ET.parse(write_junit(tmp_path / "r.xml", "s", [Case("frame 1", "c", failure=msg)])).getroot()
    assert root.find(".//failure").get("message") == "label 'Chin??[31m' <b>&amp;</b> ?"
