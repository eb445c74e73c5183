"""Issue 33: jaxsmc's subset simulation and FORM + importance sampling beside OpenTURNS's, on the
same limit states at the same number of samples (studies/rare_events_references.py): the CoV of
repeated estimates side by side, and the wall time of one run side by side (printed, never
asserted). OpenTURNS is in the dev extra only."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "studies"))

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("case", ["linear-50d-1e-06", "linear-200d-1e-06", "four-branch"])
def test_side_by_side_with_openturns(case):
    pytest.importorskip("openturns")
    import rare_events_references as ref

    cases = {
        "linear-50d-1e-06": lambda: ref.linear_case(50, 1e-6),
        "linear-200d-1e-06": lambda: ref.linear_case(200, 1e-6),
        "four-branch": ref.four_branch_case,
    }
    res = ref.references([cases[case]()], n=1000, repeats=20)
    row = res["cases"][case]
    truth = row["truth"]
    print(f"\n{case} (truth {truth:.4g}, n = 1000, 20 runs, OpenTURNS {res['openturns']}):")
    for est in ("jaxsmc_subset", "openturns_subset", "jaxsmc_importance", "openturns_importance"):
        r = row[est]
        print(
            f"  {est:22s} mean {r['mean']:.4g} ({r['error']:+.1%}), CoV {r['cov_of_estimates']:.3f}"
            f" (reported {r['reported_cov']:.3f}), {r['calls']:.0f} calls, "
            f"{r['wall_s'] * 1e3:.1f} ms a run"
        )
    # same work: subset simulation's calls per level and importance sampling's samples agree
    assert abs(row["jaxsmc_subset"]["calls"] / row["openturns_subset"]["calls"] - 1) < 0.35
    for est in ("jaxsmc_subset", "openturns_subset", "jaxsmc_importance"):
        assert abs(row[est]["error"]) < 0.3, (est, row[est])
