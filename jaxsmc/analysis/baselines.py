"""Gradient-free baselines a tuning is compared with, at the same number of rollouts.

``cma_es``: a small NumPy (μ/μ_w, λ)-CMA-ES; ``cma_baseline``: it from the starting gains in θ,
each candidate scored by the caller (``jaxsmc.analysis.tune``: the true controller on the training
batch), its pick chosen by the tuner's selection rule.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["cma_es", "cma_baseline"]


def cma_es(f, x0, sigma0: float, evaluations: int, popsize: int | None = None, seed: int = 0):
    """Minimise ``f(X (λ, P)) -> (λ,)`` by CMA-ES (Hansen's (μ/μ_w, λ) with rank-one and rank-μ
    updates and cumulative step-size adaptation) within ``evaluations`` candidate evaluations;
    a last partial generation is scored but not used to adapt. Returns (best x, best f,
    history of the best f after each generation, generations)."""
    x0 = np.asarray(x0, dtype=np.float64)
    n = x0.size
    lam = popsize or 4 + int(3 * math.log(n))
    mu = lam // 2
    w = math.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1.0 / np.sum(w**2)
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chi = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    rng = np.random.default_rng(seed)
    mean, sigma = x0.copy(), float(sigma0)
    C, pc, ps = np.eye(n), np.zeros(n), np.zeros(n)
    best_x, best_f, history, used, gen = x0.copy(), np.inf, [], 0, 0
    while used < evaluations:
        m = min(lam, evaluations - used)
        vals, vecs = np.linalg.eigh(C)
        d = np.sqrt(np.maximum(vals, 1e-20))
        z = rng.standard_normal((lam, n))
        y = (z * d) @ vecs.T
        X = mean + sigma * y
        fx = np.asarray(f(X[:m]), dtype=np.float64)
        used += m
        fx = np.where(np.isfinite(fx), fx, np.inf)
        j = int(np.argmin(fx))
        if fx[j] < best_f:
            best_f, best_x = float(fx[j]), X[j].copy()
        history.append(best_f)
        if m < lam:
            break
        gen += 1
        order = np.argsort(fx)[:mu]
        y_w = w @ y[order]
        mean = mean + sigma * y_w
        c_inv_sqrt = vecs @ np.diag(1 / d) @ vecs.T
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * (c_inv_sqrt @ y_w)
        hsig = np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * gen)) / chi < 1.4 + 2 / (n + 1)
        pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * y_w
        rank_mu = (y[order].T * w) @ y[order]
        C = (
            (1 - c1 - cmu) * C
            + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C)
            + cmu * rank_mu
        )
        sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chi - 1))
    return best_x, best_f, np.asarray(history), gen


def cma_baseline(evaluate, theta0, *, start, n_train, rollouts, sigma, seed, selection):
    """CMA-ES from θ0 (σ0 = ``sigma``) within ``rollouts`` rollouts, ``n_train`` per candidate,
    the start's score included: ``evaluate(x) -> (objective, failed)`` scores a candidate θ,
    ``start`` = (objective, failed) of θ0, already scored. The pick follows the tuner's
    ``selection``: ``"fewest-failures"`` (fewest failures first, then the lowest objective; θ0 on a
    tie) or ``"objective"``. Returns (the baseline's record for results.json, the picked θ)."""
    budget = (rollouts - n_train) // n_train
    seen = [(start[0], start[1], np.asarray(theta0, np.float64))]

    def f(X):
        out = []
        for x in X:
            J, failed = evaluate(x)
            seen.append((J, failed, np.asarray(x)))
            out.append(seen[-1][0])
        return out

    _, _, history, gens = cma_es(f, np.asarray(theta0, np.float64), sigma, budget, seed=seed)
    rank = (lambda s: s[0]) if selection == "objective" else (lambda s: (s[1], s[0]))
    fx, failed_x, x = min((s for s in seen if math.isfinite(s[0])), key=rank)
    info = {
        "method": f"CMA-ES from the paper's gains in θ, sigma0 = {sigma:g}, "
        "true controller on the training batch",
        "rollouts": int(n_train * (1 + budget)),
        "candidates": int(budget),
        "generations": int(gens),
        "train_objective": fx,
        "train_failed": failed_x,
        "history": [float(h) for h in history],
    }
    return info, x
