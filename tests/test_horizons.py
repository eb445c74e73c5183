"""A horizon the scenario's tables in time do not cover is refused, on every path: past the end of
the reentry's guidance table (its nominal trajectory and TV-LQR gain) the reference would hold its
last point, a run that no longer follows the nominal yet can be scored a success. The other
systems' references are closed-form functions of t, defined at every time."""

import dataclasses

import numpy as np
import pytest

import jaxsmc as js
from tests.test_reliability import _refused


@pytest.mark.parametrize(
    "cmd",
    [
        ["simulate", "rlv-case1", "--set", "t_final=1600"],
        ["simulate", "rlv-case2", "--set", "t_final=1548.5", "--sample", "3"],
        ["montecarlo", "rlv-case1", "--set", "t_final=3000", "--samples", "2"],
        ["tune", "rlv-case2", "--set", "t_final=1549", "--samples", "2", "--steps", "1"],
    ],
)
def test_cli_refuses_a_horizon_past_the_guidance_table(cmd):
    line = _refused(*cmd, match="is past the end of ref_params (GuidanceTable) at 1548 s")
    assert "t_final=" in line and "set t_final <= 1548" in line


def test_python_paths_refuse_a_horizon_past_the_table():
    sc = js.scenarios.get("rlv-case1")
    assert sc.ref_params.span() == (0.0, 1548.0) and sc.t_final == 1548.0
    sc.validate()  # the registered horizon is the table's last point: covered
    late = sc.replace(t_final=1548.5)
    match = r"t_final=1548.5 s is past the end of ref_params \(GuidanceTable\) at 1548 s"
    for run in (
        lambda: js.simulate(late),
        lambda: js.monte_carlo(late, n=2, progress=False),
        lambda: js.tune(late, n_train=2, n_val=2, steps=1, progress=False),
    ):
        with pytest.raises(ValueError, match=match):
            run()
    # a table that starts after the run does is refused too
    tb = sc.ref_params
    with pytest.raises(ValueError, match=r"ref_params \(GuidanceTable\) starts at 10 s"):
        sc.replace(ref_params=tb.replace(t0=np.asarray(10.0))).replace(t_final=100.0).validate()


def test_any_leaf_with_a_span_is_checked():
    """The check is the Scenario's, for any field's table in time (a user's own plant too)."""

    @dataclasses.dataclass(frozen=True)
    class Profile:
        end: float

        def span(self):
            return 0.0, self.end

    sc = js.scenarios.get("flexarm-regulation", t_final=0.2)
    sc.replace(model=Profile(0.2)).validate()
    with pytest.raises(ValueError, match=r"past the end of model \(Profile\) at 0.1 s"):
        sc.replace(model=Profile(0.1)).validate()
