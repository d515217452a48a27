"""gate --junit FILE: the gate as JUnit XML that a CI system reads, one test case per
expectation (a failure naming each shortfall), plus completeness and, under --strict,
coverage; the exit code is the gate's."""

from __future__ import annotations

from xml.etree import ElementTree as ET

import pytest
from cli_scenes import HOLDS, TINY

from sphverify.cli import main

SCENE = TINY

EXPECTED = HOLDS + """
[[expect]]
scene = "tiny"
operator = "gradient"
treatment = ["truncation", "shepard"]
region = "interior"
norm = "linf"
verdict = "consistent"
order = 5.0
source = "deliberately wrong"

[[expect]]
scene = "no-such-scene"
verdict = "exact"
source = "matches nothing"
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("junit")
    (tmp / "scene.toml").write_text(SCENE)
    (tmp / "expected.toml").write_text(EXPECTED)
    assert main(["run", str(tmp / "scene.toml"), "--out", str(tmp / "out"), "--executor",
                 "serial", "--no-figures"]) == 0
    return tmp


def _gate(tmp, *extra):
    return main(["gate", "--results", str(tmp / "out"), "--expected", str(tmp / "expected.toml"),
                 "--scenes", str(tmp / "scene.toml"), "--junit", str(tmp / "gate.xml"), *extra])


def _cases(path):
    root = ET.parse(path).getroot()
    suite = root.find("testsuite")
    return suite, {c.get("name"): c for c in suite.iter("testcase")}


def test_one_test_case_per_expectation_and_the_failures_named(results, capsys):
    assert _gate(results) == 1
    suite, cases = _cases(results / "gate.xml")
    assert suite.get("tests") == "4" and suite.get("failures") == "2"
    first, wrong, nothing, complete = cases.values()
    assert first.find("failure") is None and "1 rows; source: (1 - gamma)" in first.find(
        "system-out").text
    failure = wrong.find("failure")
    assert failure.get("type") == "2 shortfall(s)"
    assert failure.text.count("\n") == 1 and "expected +5.00" in failure.text
    assert "missing result: no case matches scene=no-such-scene" in nothing.find(
        "failure").get("message")
    assert complete.get("name").startswith("completeness") and complete.find("failure") is None
    printed = capsys.readouterr().out
    assert printed.count("FAIL ") == 3                   # the same shortfalls on the terminal


def test_strict_adds_the_coverage_case(results):
    assert _gate(results, "--strict") == 1
    suite, cases = _cases(results / "gate.xml")
    coverage = [c for name, c in cases.items() if name.startswith("coverage")]
    assert suite.get("tests") == "5" and len(coverage) == 1
    assert "not covered by any expectation: tiny" in coverage[0].find("failure").text


def test_a_junit_path_that_cannot_be_written_is_one_line_exit_2(results, capsys):
    folder = results / "a-folder"
    folder.mkdir()
    code = main(["gate", "--results", str(results / "out"), "--junit", str(folder)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "is a folder, not a file" in err
