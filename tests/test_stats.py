import numpy as np
import pytest
from scipy import stats as sps

from jaxsmc import stats


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (480, 500), (1, 4096)])
def test_binomial_intervals_match_scipy(k, n):
    lo, hi = stats.clopper_pearson_interval(k, n)
    ref = sps.binomtest(k, n).proportion_ci(0.95, method="exact")
    assert lo == pytest.approx(ref.low, abs=1e-9) and hi == pytest.approx(ref.high, abs=1e-9)
    lo, hi = stats.wilson_interval(k, n)
    ref = sps.binomtest(k, n).proportion_ci(0.95, method="wilson")
    assert lo == pytest.approx(ref.low, abs=1e-9) and hi == pytest.approx(ref.high, abs=1e-9)


def test_normal_quantile():
    for p in (1e-6, 0.01, 0.3, 0.5, 0.975, 1 - 1e-9):
        assert stats.normal_quantile(p) == pytest.approx(sps.norm.ppf(p), abs=1e-9)


def test_t_quantile_matches_scipy():
    for df in (1, 2, 3, 4, 7, 30, 1000, 10_000):
        for p in (0.6, 0.9, 0.975, 0.995, 0.9995, 1e-6, 0.025):
            assert stats.t_quantile(p, df) == pytest.approx(sps.t.ppf(p, df), rel=1e-9)
    assert stats.t_quantile(0.5, 3) == 0.0
    with pytest.raises(ValueError, match="degrees of freedom must be > 0"):
        stats.t_quantile(0.9, 0)


def test_paired_interval_at_small_n_is_the_t_interval():
    """Four pairs: the interval on 3 degrees of freedom (t = 3.18), not the normal one (1.96),
    which covers the true difference only about 82 % of the time there."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 1.0, 4), rng.normal(0.0, 1.0, 4)
    d = stats.paired_difference(a, b)
    ref = sps.ttest_rel(a, b).confidence_interval(0.95)
    np.testing.assert_allclose(d["ci"], [ref.low, ref.high], rtol=1e-9)
    assert d["method"] == "Student t, 3 degrees of freedom"
    assert d["t"] == pytest.approx(sps.ttest_rel(a, b).statistic, rel=1e-12)
    covered = 0
    for _ in range(2000):
        x = rng.normal(0.0, 1.0, 4)
        lo, hi = stats.paired_difference(x, np.zeros(4))["ci"]
        covered += lo <= 0.0 <= hi
    assert 0.93 <= covered / 2000 <= 0.97
    assert stats.paired_difference([1.0], [0.0])["ci"] == [-np.inf, np.inf]


def test_paired_interval_covers_true_difference():
    """Coverage on a synthetic case with a known difference: a shared, large sample-to-sample
    term plus small independent noise. The paired interval covers 0.1 about 95 % of the time and
    is far narrower than the interval of two independent means."""
    rng = np.random.default_rng(0)
    covered, widths, unpaired = 0, [], []
    trials = 400
    for _ in range(trials):
        common = rng.lognormal(0.0, 1.0, 200)
        a = common + 0.1 + rng.normal(0, 0.05, 200)
        b = common + rng.normal(0, 0.05, 200)
        d = stats.paired_difference(a, b)
        covered += d["ci"][0] <= 0.1 <= d["ci"][1]
        widths.append(d["ci"][1] - d["ci"][0])
        unpaired.append(2 * 1.96 * np.sqrt(a.var(ddof=1) / 200 + b.var(ddof=1) / 200))
    assert 0.92 <= covered / trials <= 0.98
    assert np.mean(widths) < 0.1 * np.mean(unpaired)
    # every difference the same: z is 0 for none, and carries the difference's sign otherwise
    same = np.ones(5)
    assert stats.paired_difference(same, same)["t"] == 0.0
    assert stats.paired_difference(same, same + 0.5)["t"] == -np.inf


def test_cvar_bootstrap_and_sample_size():
    v = np.arange(1, 101, dtype=float)
    assert stats.cvar(v, 0.95) == pytest.approx(np.mean([96, 97, 98, 99, 100]))
    est, lo, hi = stats.bootstrap_percentile(np.random.default_rng(1).normal(size=2000), 50)
    assert lo < est < hi and lo < 0 < hi
    n = stats.samples_for_proportion(0.02, p=0.95)
    lo, hi = stats.wilson_interval(round(0.95 * n), n)
    assert hi - lo == pytest.approx(0.02, rel=0.05)
    n = stats.samples_for_mean(0.1, std=1.0)  # the smallest n whose t-interval is 0.1 wide
    assert (
        2 * sps.t.ppf(0.975, n - 1) / np.sqrt(n)
        <= 0.1
        < 2 * sps.t.ppf(0.975, n - 2) / np.sqrt(n - 1)
    )
    assert stats.samples_for_mean(2.0, std=1.0) == 7  # the normal n, 4, would give a 3.2 wide one
    with pytest.raises(ValueError, match="interval width must be in"):
        stats.samples_for_proportion(0.0)


def test_spearman_matches_scipy():
    rng = np.random.default_rng(2)
    x = rng.normal(size=300)
    y = x**3 + rng.normal(size=300) * 0.5
    y[:10] = y[0]  # ties
    assert stats.spearman(x, y) == pytest.approx(sps.spearmanr(x, y).statistic, abs=1e-12)


def test_paired_proportion_interval_covers_and_never_collapses():
    """Newcombe's paired interval: about 95 % coverage on correlated success pairs, and a
    non-degenerate interval around 0 when every pair agrees (the normal interval's [0, 0])."""
    rng = np.random.default_rng(0)
    true = 0.9 - (0.85 * 0.95 + 0.15 * 0.05)
    covered, trials = 0, 400
    for _ in range(trials):
        u = rng.random(200)
        a, b = u < 0.9, (u < 0.85) ^ (rng.random(200) < 0.05)
        d = stats.paired_proportion_difference(a, b)
        covered += d["ci"][0] <= true <= d["ci"][1]
        assert d["mean"] == pytest.approx(a.mean() - b.mean())
    assert 0.92 <= covered / trials <= 0.98
    same = stats.paired_proportion_difference(np.ones(4096, bool), np.ones(4096, bool))
    lo, hi = same["ci"]
    assert lo < 0 < hi and hi - lo < 0.002
    assert stats.paired_difference(np.ones(4096), np.ones(4096))["ci"] == [0.0, 0.0]
    # a − b and b − a mirror each other
    a, b = rng.random(300) < 0.7, rng.random(300) < 0.6
    ab, ba = stats.paired_proportion_difference(a, b), stats.paired_proportion_difference(b, a)
    np.testing.assert_allclose(ab["ci"], [-ba["ci"][1], -ba["ci"][0]], atol=1e-12)


@pytest.mark.slow
def test_cli_paired_interval_at_four_samples_is_the_t_interval(tmp_path):
    """`jaxsmc montecarlo --samples 4 --controllers a,b`: the report's paired interval is the
    t-interval on 3 degrees of freedom of the per-sample differences, and says so."""
    import re
    import subprocess
    import sys

    out = tmp_path / "mc"
    r = subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", "montecarlo", "flexarm-tracking",
         "--set", "t_final=0.1", "--samples", "4", "--controllers", "asosmc,smc",
         "--out", str(out), "--quiet", "--envelope", "0"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    from jaxsmc import MonteCarloResult

    iae = {
        c: MonteCarloResult.load(out / "runs" / c / "result.npz").total("iae")
        for c in ("asosmc", "smc")
    }
    d = iae["smc"] - iae["asosmc"]
    ref = sps.ttest_1samp(d, 0.0).confidence_interval(0.95)
    report = (out / "report.md").read_text()
    assert "95 % t-interval" in report and "Student t on n − 1 degrees of freedom" in report
    paired = report.split("## Paired comparison")[1]
    row = next(line for line in paired.splitlines() if line.startswith("| smc |"))
    lo, hi = (float(v) for v in re.search(r"\[([-+0-9.e]+), ([-+0-9.e]+)\]", row).groups())
    np.testing.assert_allclose([lo, hi], [ref.low, ref.high], rtol=1e-3)  # 4 significant digits
    normal = d.mean() + np.array([-1, 1]) * 1.959964 * d.std(ddof=1) / 2
    assert not np.allclose([lo, hi], normal, rtol=0.05)  # the check above can fail
