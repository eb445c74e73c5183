"""A study from Python (``js.run_study``): the library under ``jaxsmc montecarlo``, with its
folder protocol (record, lock, resume) and a report composed of the results' sections."""

import json

import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.reporting import Section, report_section
from jaxsmc.reporting.report import write_report
from jaxsmc.storage import ResultsFolderError

ARM = "flexarm-tracking"


def _arm(**kw):
    return js.scenarios.get(ARM, t_final=0.2, **kw)


@pytest.mark.slow
def test_a_study_from_python_reports_itself_and_resumes(tmp_path):
    out = tmp_path / "study"
    lines = []
    kw = dict(controllers=["smc", "asosmc"], out=out, envelope=0, progress=False, log=lines.append)
    st = js.run_study(_arm(), 4, seed=3, sensitivity=2, **kw)
    assert isinstance(st, js.StudyResult) and st.report == out / "report.md"
    assert [mc.controller for mc in st.results] == ["asosmc", "smc"]  # the scenario's first
    assert st.comparison.baseline == "asosmc" and st.sensitivity is not None
    assert st.worst_case is None
    record = json.loads((out / "study.json").read_text())
    assert record == {
        "format": "jaxsmc-study/1",
        "scenario": ARM,
        "controllers": ["asosmc", "smc"],
        "samples": 4,
        "seed": 3,
        "chunk_size": None,
    }
    text = st.report.read_text()
    for heading in ("# Monte-Carlo report: flexarm-tracking", "## Paired comparison against "
                    "asosmc", "## Sensitivity of ", "## Failures", "## Files"):  # fmt: skip
        assert heading in text, heading
    summary = json.loads(json.dumps(st.summary(), default=float))
    assert set(summary["comparison"]["controllers"]) == {"asosmc", "smc"}
    assert summary["sensitivity"]["n"] == 2 and summary["worst_case"] is None

    with pytest.raises(ResultsFolderError, match=r"pass resume=True to continue it"):
        js.run_study(_arm(), 4, seed=3, **kw)
    with pytest.raises(ResultsFolderError, match=r"differs in: seed \(3 there, 4 here\)"):
        js.run_study(_arm(), 4, seed=4, resume=True, **kw)
    # the resume keeps the sensitivity section (and says so), and ends where the run did
    again = js.run_study(_arm(), 4, seed=3, resume=True, **kw)
    assert lines[-1] == (
        "jaxsmc: note: sensitivity 2, as in this study's last report (sensitivity 0 leaves the "
        "section out)"
    )
    assert again.report.read_text() == text
    for a, b in zip(st.results, again.results, strict=True):
        np.testing.assert_array_equal(a.metrics["iae"], b.metrics["iae"])


def test_a_study_checks_its_arguments_before_the_first_rollout(tmp_path):
    sc = _arm()
    for kw, match in (
        ({"metric": "nope"}, r"metric: unknown metric 'nope'; this scenario has"),
        ({"sensitivity": 1, "out": tmp_path / "a"}, "sensitivity needs at least 2 samples"),
        ({"worst_case": 2}, "worst_case adds a section to the report: give out=DIR too"),
        ({"envelope": 5, "out": tmp_path / "b"}, "envelope 5 is more than the study's n 4"),
        ({"controllers": ["nope"]}, "nope"),
    ):
        with pytest.raises(ValueError, match=match):
            js.run_study(sc, 4, progress=False, **kw)
    assert not any(tmp_path.iterdir())  # nothing was written


@pytest.mark.slow
def test_every_result_has_a_summary_and_a_report_section(tmp_path):
    sc, sampler = _arm(), js.scenarios.sampler(ARM)
    comp = js.compare(sc, ["asosmc", "smc"], n=3, seed=0, progress=False)
    sens = js.sensitivity(sc, sampler, n=2, seed=0)
    worst = js.worst_case(sc, sampler, n_starts=1, steps=1, seed=0)
    for result, heading in (
        (comp.results["smc"], "Monte Carlo of smc on flexarm-tracking"),
        (comp, "Paired comparison against asosmc"),
        (sens, f"Sensitivity of {sens.objective} (asosmc)"),
        (worst, f"Worst case of {worst.objective} (asosmc)"),
    ):
        section = report_section(result)
        assert isinstance(section, Section) and section.heading == heading
        assert section.markdown().startswith(f"## {heading}\n\n")
        json.dumps(result.summary(), default=float)  # JSON data
    with pytest.raises(TypeError, match="no report section for a dict"):
        report_section({})
    # write_report composes them: a Comparison (baseline first) and further sections
    extra = Section("Notes", ("written by hand",))
    path = write_report(comp, tmp_path / "r", sections=[sens, worst, extra])
    text = path.read_text()
    headings = ("Paired comparison against asosmc", "Sensitivity", "Worst case", "Notes",
                "Failures", "Files")  # fmt: skip
    order = [text.index(f"## {h}") for h in headings]
    assert order == sorted(order)
    assert "| asosmc |" in text.split("## Paired")[0].split("| controller |")[1].split("\n")[2]
