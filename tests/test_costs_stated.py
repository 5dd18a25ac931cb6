"""Every test file states its cost (``tests/costs.py``), and the cost tool reads a JUnit
report, states a cost in a docstring and replaces a stated one.

Cost: under 1 s on one test worker."""

import pytest

from tests import costs


@pytest.mark.parametrize("path", costs.test_files(), ids=lambda p: str(p.relative_to(costs.REPO)))
def test_every_test_file_states_its_cost(path):
    assert costs.stated_cost(path) is not None, (
        f"{path.relative_to(costs.REPO)}: its module docstring must end with "
        "'Cost: about N s on one test worker.' (make test-costs measures it)"
    )


def test_a_cost_is_stated_then_replaced(tmp_path):
    path = tmp_path / "test_example.py"
    path.write_text('"""Checks something.\n"""\n\nimport os\n')
    assert costs.stated_cost(path) is None
    costs.write_cost(path, 12.4)
    assert (
        path.read_text()
        == '"""Checks something.\n\nCost: about 12 s on one test worker.\n"""\n\nimport os\n'
    )
    assert costs.stated_cost(path) == 12
    costs.write_cost(path, 0.2)
    assert costs.stated_cost(path) == 0.5
    assert path.read_text().count("Cost:") == 1
    one_line = tmp_path / "test_one_line.py"
    one_line.write_text('"""One line."""\nx = 1\n')
    costs.write_cost(one_line, 3.0)
    assert one_line.read_text() == '"""One line.\n\nCost: about 3 s on one test worker."""\nx = 1\n'


def test_a_file_without_a_docstring_is_refused(tmp_path):
    path = tmp_path / "test_bare.py"
    path.write_text("import os\n")
    with pytest.raises(SystemExit, match="test_bare.py: no module docstring"):
        costs.write_cost(path, 1.0)


def test_seconds_per_file_from_a_junit_report(tmp_path):
    report = tmp_path / "report.xml"
    report.write_text(
        '<testsuites><testsuite name="pytest">'
        '<testcase classname="tests.test_camera" name="a" time="1.5"/>'
        '<testcase classname="tests.test_camera" name="b" time="2.0"/>'
        '<testcase classname="tests.evaluate.test_voc" name="c" time="0.25"/>'
        '<testcase classname="elsewhere.test_x" name="d" time="9"/>'
        "</testsuite></testsuites>"
    )
    assert costs.measured_costs(report) == {
        "tests/test_camera.py": 3.5,
        "tests/evaluate/test_voc.py": 0.25,
    }
    (tmp_path / "broken.xml").write_text("<testsuites>")
    with pytest.raises(SystemExit, match="broken.xml: cannot read the JUnit report"):
        costs.measured_costs(tmp_path / "broken.xml")
