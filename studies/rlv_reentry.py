"""Paper C reproduction: the RLV's reentry under integrated guidance and TV-HOSM attitude control.

    python studies/rlv_reentry.py [--smoke] [--out DIR]

Runs ``rlv-case1`` (r = 2, tf = 2 s) and ``rlv-case2`` (virtual control, r = 3, tf = 2, 5, 10 s)
over the whole reentry (``--smoke``: the first SMOKE_T seconds), with ΔI = 10 % I and the
disturbance of eq. (47) on the plant, and writes DIR/results.json, DIR/report.md and figures like
the paper's Figs. 4-8 (trajectory and path constraints against their limits, attitude tracking,
close-ups of the first seconds, body rates and moments for each tf).

Measured (keys of results.json):
- ``coefficients``: a[j, l] of eq. (39) for r = 2 and 3 (``tvhosm.coefficients``).
- ``convergence_time_s[case][tf]``: the first time after which every attitude error
  |Θ − Θn| stays below 1e-3 rad up to SETTLE_WINDOW = 20 s (the prescribed-time window), from the
  streaming metric ``settle_inner.error`` (every 0.5 ms step).
- ``overshoot_deg[case][tf]``: the largest error of the sign opposite to the initial error before
  tf, per channel (0: no overshoot).
- ``max_path[constraint]`` (over all runs) beside ``limit[constraint]``, and per run.
- ``terminal[case][tf]``: h, V, γ at the end against TAEM (``taem``).
- ``peak_moment[case][tf]``: max |M| per axis (ft·lbf), and ``peak_moment_smoothed`` of its 50 ms
  moving mean; ``moment_jump``: the change of the 20 ms mean moment across tf, beside
  ``moment_step_elsewhere`` (its largest value at other times); ``peak_rate_deg_s``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _common import command, md_table, parse_args, write_json  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.controllers import tvhosm  # noqa: E402
from jaxsmc.reporting.plotting import new_figure, save  # noqa: E402
from jaxsmc.sim.rollout import rollout  # noqa: E402
from jaxsmc.systems import reentry as rv  # noqa: E402
from jaxsmc.systems.reentry import scenarios as rs  # noqa: E402
from jaxsmc.systems.reentry import trajectory as rt  # noqa: E402

RUNS = (("case1", (2.0,)), ("case2", (2.0, 5.0, 10.0)))
SMOKE_T = 12.0
#: Log every LOG steps (10 ms) for the close-ups; the moment jump is measured on the 0.5 ms grid
#: of the first CLOSE seconds, logged at every step.
LOG = 20
CLOSE = 12.0
CHANNELS = ("alpha", "beta", "sigma")
#: Window of the moment-step measure (s) and of the smoothed peak moment (samples of 0.5 ms).
JUMP_WINDOW = 0.02
SMOOTH = 100
LABEL = {"alpha": "α", "beta": "β", "sigma": "σ"}


def _batched(sc, tfs, log_every):
    """One rollout per tf, vmapped (the gains differ only in the leaf tf)."""
    core = sc.core()

    def one(tf):
        g = core.gains.replace(inner=core.gains.inner.replace(tf=tf))
        return rollout(core.replace(gains=g), log_every=log_every)

    res = jax.jit(jax.vmap(one))(jnp.asarray(tfs, jnp.float32))
    return jax.tree_util.tree_map(np.asarray, res)


def _lane(res, i):
    return jax.tree_util.tree_map(lambda a: a[i], res)


def run(case, tfs, t_final):
    sc = js.scenarios.get(f"rlv-{case}", t_final=t_final)
    close = _batched(js.scenarios.get(f"rlv-{case}", t_final=min(CLOSE, t_final)), tfs, 1)
    whole = close if t_final <= CLOSE else _batched(sc, tfs, LOG)  # a smoke run: one rollout
    return sc, [(_lane(whole, i), _lane(close, i)) for i in range(len(tfs))]


def _moving_mean(u, n):
    """Mean over the last ``n`` samples (n, 3) -> (N − n + 1, 3)."""
    c = np.cumsum(np.vstack([np.zeros((1, u.shape[1])), u]), axis=0)
    return (c[n:] - c[:-n]) / n


def _jumps(t, u, tf):
    """|mean M over [τ, τ + W) − mean M over [τ − W, τ)| at τ = tf, and its largest value at the
    other times τ on a 0.05 s grid (away from tf by more than 0.1 s, after 0.2 s): a step of the
    moment filtered of the sampled loop's chatter, at tf and elsewhere."""
    dt = float(t[2] - t[1])
    w = int(round(JUMP_WINDOW / dt))
    mean = _moving_mean(u, w)  # mean[k] = mean of u[k : k + w]

    def step(tau):
        k = int(round(tau / dt))
        return np.abs(mean[k] - mean[k - w])

    others = [tau for tau in np.arange(0.2, t[-1] - JUMP_WINDOW, 0.05) if abs(tau - tf) > 0.1]
    return step(tf), np.max([step(tau) for tau in others], axis=0)


def measure(sc, tf, whole, close) -> dict:
    m = whole.metrics
    log = close.log
    t = np.asarray(log["t"])
    err = np.asarray(log["signals"]["inner.error"])
    u = np.asarray(log["u"])
    e0 = err[1]  # the first step's error (row 0 is before the first control sample)
    before = (t > 0) & (t < tf)
    opposite = np.where(np.sign(e0)[None, :] * err[before] < 0, np.abs(err[before]), 0.0)
    jump, typical = _jumps(t, u, tf)
    smooth = np.abs(_moving_mean(u, SMOOTH)).max(axis=0)
    x = np.asarray(whole.log["x"])
    final = x[-1]
    return {
        "convergence_time_s": float(np.max(m["settle_inner.error"])),
        "convergence_time_per_channel_s": dict(zip(CHANNELS, m["settle_inner.error"].tolist())),
        "initial_error_deg": dict(zip(CHANNELS, np.rad2deg(e0).tolist())),
        "overshoot_deg": dict(zip(CHANNELS, np.rad2deg(opposite.max(axis=0)).tolist())),
        "max_error_after_tf_deg": dict(
            zip(CHANNELS, np.rad2deg(np.abs(err[t > tf]).max(axis=0)).tolist())
        ),
        "max_error_after_tf_whole_run_deg": dict(
            zip(
                CHANNELS,
                np.rad2deg(
                    np.abs(
                        np.asarray(whole.log["signals"]["inner.error"])[
                            np.asarray(whole.log["t"]) > tf
                        ]
                    ).max(axis=0)
                ).tolist(),
            )
        ),  # fmt: skip
        "path": {n: float(m[f"peak_outer.{n}"]) for n in rv.PATH_NAMES},
        "terminal": {
            "t_s": float(np.asarray(whole.log["t"])[-1]),
            "h_ft": float(final[0]),
            "V_ft_s": float(final[3]),
            "gamma_deg": float(np.rad2deg(final[4])),
            "miss_from_nominal": dict(zip(("h_ft", "V_ft_s", "gamma_rad"), m["terminal"].tolist())),
        },  # fmt: skip
        "peak_moment": dict(zip(rv.INPUT_NAMES, m["u_peak"].tolist())),
        "peak_moment_smoothed": dict(zip(rv.INPUT_NAMES, smooth.tolist())),
        "moment_jump": dict(zip(rv.INPUT_NAMES, jump.tolist())),
        "moment_step_elsewhere": dict(zip(rv.INPUT_NAMES, typical.tolist())),
        "peak_rate_deg_s": dict(
            zip(("p", "q", "r"), np.rad2deg(np.abs(x[:, 9:12]).max(axis=0)).tolist())
        ),
        "diverged_at_step": int(whole.fail_step),
    }


def figures(out, runs, nominal, t_final):
    """Figs. 4-8 of paper C: trajectory and path, attitude tracking, close-ups, rates, moments."""
    files = []
    # Fig. 4: trajectory against the nominal, and the path constraints against their limits
    fig, ax = new_figure(3, 2, width=11, row_height=2.6, sharex=False)
    tn = np.asarray(nominal.t)
    xn = np.asarray(nominal.x)
    keep = tn <= t_final
    panels = (
        (0, 0, 0, "altitude h [kft]", 1e-3),
        (0, 1, 3, "speed V [kft/s]", 1e-3),
        (1, 0, 4, "flight-path angle γ [deg]", 180 / np.pi),
    )
    for r_, c_, k, lab, f in panels:
        ax[r_, c_].plot(tn[keep], xn[keep, k] * f, "k--", lw=1.5, label="nominal")
        ax[r_, c_].set_ylabel(lab)
    ax[1, 1].plot(np.rad2deg(xn[keep, 1]), np.rad2deg(xn[keep, 2]), "k--", lw=1.5, label="nominal")
    for (case, tf), (whole, _) in runs.items():
        t = np.asarray(whole.log["t"])
        x = np.asarray(whole.log["x"])
        lab = f"{case}, tf = {tf:g} s"
        for r_, c_, k, _, f in panels:
            ax[r_, c_].plot(t, x[:, k] * f, lw=0.8, label=lab)
        ax[1, 1].plot(np.rad2deg(x[:, 1]), np.rad2deg(x[:, 2]), lw=0.8, label=lab)
    ax[1, 1].set_xlabel("longitude [deg]")
    ax[1, 1].set_ylabel("latitude [deg]")
    (case, tf), (whole, _) = next(iter(runs.items()))
    t = np.asarray(whole.log["t"])
    sig = whole.log["signals"]
    for j, (name, lim, unit) in enumerate(
        (("heating_rate", rv.QDOT_MAX, "BTU/ft²/s"), ("dynamic_pressure", rv.QBAR_MAX, "lbf/ft²"))
    ):
        a = ax[2, j]
        for (c2, tf2), (w2, _) in runs.items():
            a.plot(np.asarray(w2.log["t"]), np.asarray(w2.log["signals"][f"outer.{name}"]),
                   lw=0.8, label=f"{c2}, tf = {tf2:g} s")  # fmt: skip
        a.axhline(lim, color="r", ls=":", label="limit")
        a.set_ylabel(f"{name.replace('_', ' ')} [{unit}]")
        a.set_xlabel("time [s]")
    ax[0, 0].legend(fontsize=7)
    ax[2, 0].legend(fontsize=7)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    for a in (ax[0, 0], ax[0, 1], ax[1, 0]):
        a.set_xlabel("time [s]")
    n_max = max(float(np.max(np.asarray(w.log["signals"]["outer.load_factor"])))
                for w, _ in runs.values())  # fmt: skip
    fig.suptitle(
        f"Reentry trajectory against the nominal and path constraints (load factor peak "
        f"{n_max:.2f} g, limit {rv.N_MAX:g} g)"
    )
    files.append(save(fig, out / "fig4_trajectory_path.png").name)
    del sig, t, case, tf

    # Fig. 5: attitude tracking over the whole reentry (case 1), body rates and moments
    (case, tf), (whole, _) = next(iter(runs.items()))
    t = np.asarray(whole.log["t"])
    x = np.asarray(whole.log["x"])
    cmd = np.asarray(whole.log["signals"]["command"])
    fig, ax = new_figure(3, 2, width=11, row_height=2.3)
    for i, ch in enumerate(CHANNELS):
        ax[i, 0].plot(t, np.rad2deg(cmd[:, i]), "k--", lw=1.2, label="guidance command")
        ax[i, 0].plot(t, np.rad2deg(x[:, 6 + i]), lw=0.8, label="response")
        ax[i, 0].set_ylabel(f"{LABEL[ch]} [deg]")
        ax[i, 1].plot(t, np.asarray(whole.log["u"])[:, i], lw=0.6)
        ax[i, 1].set_ylabel(f"{rv.INPUT_NAMES[i]} [ft·lbf]")
    ax[0, 0].legend(fontsize=7)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    ax[-1, 0].set_xlabel("time [s]")
    ax[-1, 1].set_xlabel("time [s]")
    fig.suptitle(f"Attitude tracking of the guidance commands, {case} (tf = {tf:g} s), and moments")
    files.append(save(fig, out / "fig5_attitude_case1.png").name)

    # Figs. 6-8: close-ups of the first seconds per run: error, body rates, moments
    fig, ax = new_figure(3, 3, width=13, row_height=2.5)
    for (case, tf), (_, close) in runs.items():
        t = np.asarray(close.log["t"])
        err = np.rad2deg(np.asarray(close.log["signals"]["inner.error"]))
        x = np.asarray(close.log["x"])
        u = np.asarray(close.log["u"])
        lab = f"{case}, tf = {tf:g} s"
        for i in range(3):
            ax[0, i].plot(t, err[:, i], lw=0.9, label=lab)
            ax[1, i].plot(t, np.rad2deg(x[:, 9 + i]), lw=0.9, label=lab)
            ax[2, i].plot(t, u[:, i], lw=0.9, label=lab)
    for i, ch in enumerate(CHANNELS):
        ax[0, i].set_title(f"{LABEL[ch]} − {LABEL[ch]}n [deg]", fontsize=9)
        ax[1, i].set_title(f"{'pqr'[i]} [deg/s]", fontsize=9)
        ax[2, i].set_title(f"{rv.INPUT_NAMES[i]} [ft·lbf]", fontsize=9)
        ax[2, i].set_xlabel("time [s]")
    ax[0, 0].legend(fontsize=7)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    fig.suptitle("First seconds: attitude error (converges at tf), body rates and moments per tf")
    files.append(save(fig, out / "fig6_8_closeups.png").name)
    return files


PAPER_CLAIMS = (
    "attitude tracks the guidance commands at exactly tf with no overshoot",
    "case 1 shows a large jump in the moments at tf; the virtual control of case 2 removes it",
    "body rates and moments shrink as tf grows (case 2: tf = 2, 5, 10 s)",
    "the trajectory follows the nominal and satisfies the path constraints",
)


def report(out, res, files, smoke):
    lines = [f"# Paper C: RLV reentry, guidance + TV-HOSM attitude control{' (smoke)' * smoke}", ""]
    c1 = res["runs"]["case1"]["2"]
    c2 = res["runs"]["case2"]
    conv = res["convergence_time_s"]
    lines += [
        "**Conclusion.** "
        + "; ".join(
            f"{case} tf = {tf} s converges at {v:.3g} s"
            for case, d in conv.items()
            for tf, v in d.items()
        )
        + f". Case 1's largest moment step at tf is {max(c1['moment_jump'].values()):.3g} ft·lbf, "
        f"case 2's (tf = 2 s) {max(c2['2']['moment_jump'].values()):.3g} ft·lbf. Path maxima: "
        + ", ".join(f"{k} {v:.4g} (limit {res['limit'][k]:g})" for k, v in res["max_path"].items())
        + ".",
        "",
    ]
    rows = []
    for case, d in res["runs"].items():
        for tf, r in d.items():
            rows.append([
                case, tf, r["convergence_time_s"],
                max(r["overshoot_deg"].values()),
                max(r["max_error_after_tf_whole_run_deg"].values()),
                max(r["peak_moment"].values()), max(r["peak_moment_smoothed"].values()),
                max(r["moment_jump"].values()),
                max(r["moment_step_elsewhere"].values()), max(r["peak_rate_deg_s"].values()),
            ])  # fmt: skip
    lines += [
        "## Attitude convergence, moments and rates",
        "",
        md_table(
            [
                "case",
                "tf [s]",
                "converged at [s]",
                "overshoot [deg]",
                "max error after tf, whole run [deg]",
                "peak abs M [ft·lbf]",
                "peak abs M, 50 ms mean",
                "M step at tf",
                "largest M step elsewhere",
                "peak body rate [deg/s]",
            ],
            rows,
        ),  # fmt: skip
        "",
        "Converged at: the first time after which every |Θ − Θn| ≤ 1e-3 rad up to 20 s. Overshoot: "
        "the largest error of the sign opposite to the initial one before tf. M step: the change "
        "of the 20 ms mean moment across tf, and its largest value at other times (0.05 s grid, "
        "after 0.2 s, away from tf); both filter out the chatter of the sampled loop inside the "
        "boundary layer, which the raw per-sample peak includes.",
        "",
        "## Path constraints and TAEM",
        "",
        md_table(
            [
                "case",
                "tf [s]",
                "max Q̇ [BTU/ft²/s]",
                "max q [lbf/ft²]",
                "max n [g]",
                "end t [s]",
                "h [ft]",
                "V [ft/s]",
                "γ [deg]",
            ],
            [
                [
                    case,
                    tf,
                    r["path"]["heating_rate"],
                    r["path"]["dynamic_pressure"],
                    r["path"]["load_factor"],
                    r["terminal"]["t_s"],
                    r["terminal"]["h_ft"],
                    r["terminal"]["V_ft_s"],
                    r["terminal"]["gamma_deg"],
                ]
                for case, d in res["runs"].items()
                for tf, r in d.items()
            ],
        ),  # fmt: skip
        "",
        f"Limits: Q̇ ≤ {rv.QDOT_MAX:g}, q ≤ {rv.QBAR_MAX:g}, n ≤ {rv.N_MAX:g}; TAEM: h = "
        f"{rv.TAEM_ALTITUDE:g} ft, V = {rv.TAEM_SPEED:g} ft/s, γ = −5°"
        + (" (a smoke run stops long before TAEM)." if smoke else "."),
        "",
        "## The paper's claims against the measurement",
        "",
    ]
    lines += [f"- {c}: {v}" for c, v in res["claims"].items()]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in files]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def claims(res) -> dict:
    runs = res["runs"]
    out = {}
    conv_ok = all(
        abs(r["convergence_time_s"] - float(tf)) <= 0.1 * float(tf)
        for d in runs.values() for tf, r in d.items()
    )  # fmt: skip
    over = max(max(r["overshoot_deg"].values()) for d in runs.values() for r in d.values())
    out[PAPER_CLAIMS[0]] = (
        f"{'confirmed' if conv_ok else 'not reproduced'}: convergence times "
        + ", ".join(f"{c} tf={tf}: {r['convergence_time_s']:.3g} s" for c, d in runs.items()
                    for tf, r in d.items())
        + f"; largest overshoot {over:.3g}°"
    )  # fmt: skip
    j1 = max(runs["case1"]["2"]["moment_jump"].values())
    e1 = max(runs["case1"]["2"]["moment_step_elsewhere"].values())
    j2 = max(runs["case2"]["2"]["moment_jump"].values())
    out[PAPER_CLAIMS[1]] = (
        f"{'confirmed' if j1 > 5 * max(e1, 1.0) and j2 < 0.1 * j1 else 'not reproduced'}: the "
        f"moment step at tf (20 ms means either side) is {j1:.3g} ft·lbf in case 1 (elsewhere "
        f"≤ {e1:.3g}) and {j2:.3g} in case 2"
    )
    c2 = runs["case2"]
    rates = [max(c2[tf]["peak_rate_deg_s"].values()) for tf in ("2", "5", "10")]
    moms = [max(c2[tf]["peak_moment_smoothed"].values()) for tf in ("2", "5", "10")]
    dec = all(a > b for a, b in zip(rates, rates[1:])) and all(
        a > b for a, b in zip(moms, moms[1:])
    )
    out[PAPER_CLAIMS[2]] = (
        f"{'confirmed' if dec else 'not reproduced'}: peak body rate "
        f"{', '.join(f'{v:.3g}' for v in rates)} deg/s and peak moment (50 ms mean) "
        f"{', '.join(f'{v:.3g}' for v in moms)} ft·lbf for tf = 2, 5, 10 s (raw per-sample "
        "peaks include the sampled loop's chatter: table above)"
    )
    ok = all(res["max_path"][k] <= res["limit"][k] for k in res["limit"])
    out[PAPER_CLAIMS[3]] = f"{'respected' if ok else 'violated'}: " + ", ".join(
        f"{k} {v:.4g} / {res['limit'][k]:g}" for k, v in res["max_path"].items()
    )
    return out


def main():
    args = parse_args(__doc__.splitlines()[0], "out/rlv_reentry")
    out = args.out
    t_final = SMOKE_T if args.smoke else rs.T_FINAL
    runs, results = {}, {}
    for case, tfs in RUNS:
        sc, lanes = run(case, tfs, t_final)
        results[case] = {}
        for tf, (whole, close) in zip(tfs, lanes):
            runs[(case, tf)] = (whole, close)
            results[case][f"{tf:g}"] = measure(sc, tf, whole, close)
            conv = results[case][f"{tf:g}"]["convergence_time_s"]
            print(f"{case} tf={tf:g}: converged at {conv:.3f} s")
    res = {
        "smoke": args.smoke,
        "t_final_s": t_final,
        "coefficients": {str(r): tvhosm.coefficients(r).tolist() for r in (2, 3)},
        "convergence_time_s": {c: {tf: r["convergence_time_s"] for tf, r in d.items()}
                               for c, d in results.items()},
        "max_path": {n: max(r["path"][n] for d in results.values() for r in d.values())
                     for n in rv.PATH_NAMES},
        "limit": dict(rv.PATH_LIMITS),
        "terminal": {c: {tf: r["terminal"] for tf, r in d.items()} for c, d in results.items()},
        "taem": {"h_ft": rv.TAEM_ALTITUDE, "V_ft_s": rv.TAEM_SPEED, "gamma_deg": -5.0},
        "peak_moment": {
            c: {tf: r["peak_moment"] for tf, r in d.items()} for c, d in results.items()
        },
        "runs": results,
    }  # fmt: skip
    res["claims"] = claims(res)
    files = figures(out, runs, rt.load(), t_final)
    write_json(out / "results.json", res)
    report(out, res, files, args.smoke)
    print(f"wrote {out / 'results.json'} and {out / 'report.md'}")


if __name__ == "__main__":
    command(main)
