"""Categorical inputs in reports: shown by their names, ranked by the rank correlation ratio."""

import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.analysis.montecarlo import MonteCarloResult
from jaxsmc.reporting.report import categories, rank_eta, write_report
from jaxsmc.sim.dispersion import Dispersion, Uncertain


def test_rank_eta_bounds():
    codes = np.repeat([0.0, 1.0, 2.0], 50)
    # three separated groups of 50 consecutive ranks: η² = 1 − (50² − 1)/(150² − 1)
    expected = np.sqrt(1 - (50**2 - 1) / (150**2 - 1))
    assert rank_eta(codes, codes * 10 + np.linspace(0, 1, 150)) == pytest.approx(expected)
    rng = np.random.default_rng(0)
    assert rank_eta(rng.integers(0, 3, 3000).astype(float), rng.normal(size=3000)) < 0.06


def test_labels_checked_and_dropped_with_new_choices():
    with pytest.raises(ValueError, match="fault.kind1: labels must be 2 strings"):
        Uncertain("fault.kind1", "choice", choices=(1.0, 2.0), labels=("bias",))
    disp = js.scenarios.sampler("lv-multi-fault")
    assert disp.entry("fault.kind1").labels == ("bias", "loss", "stuck", "float")
    assert disp.replace_entry("fault.kind1", choices=(1.0, 3.0)).entry("fault.kind1").labels == ()


def test_report_names_categories(tmp_path):
    n = 40
    kind = np.tile([1.0, 3.0], n // 2)
    iae = np.where(kind == 3.0, 10.0, 1.0) + np.linspace(0, 0.1, n)
    mc = MonteCarloResult(
        "toy", "smc", n, 0,
        metrics={"iae": iae[:, None]},
        inputs={"params.kind": kind, "params.k": np.linspace(0, 1, n)},
        fail_step=-np.ones(n, int), success=kind == 1.0,
    )  # fmt: skip
    disp = Dispersion(
        entries=(
            Uncertain("params.kind", "choice", choices=(1.0, 3.0), labels=("bias", "stuck")),
            Uncertain("params.k"),
        )
    )
    assert categories(disp, mc.inputs) == {"params.kind": {1.0: "bias", 3.0: "stuck"}}
    text = write_report(mc, tmp_path, sampler=disp).read_text()
    rows = [r for r in text.split("## Failures")[1].splitlines() if r.startswith("| smc |")]
    assert rows and all("| stuck |" in r for r in rows)  # every failure is a stuck engine, named
    assert (tmp_path / "metric_vs_inputs.png").stat().st_size > 10_000
