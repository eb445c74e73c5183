"""Paper A reproduction: the eight-engine launch vehicle under the §3.1 and §3.2 actuator faults.

    python studies/lv_faults.py [--smoke] [--out DIR]

Both scenarios, all four controllers, each in both discretisations of its switching: explicit (the
paper's sample and hold) and implicit (backward Euler, ``--set discretization=implicit``). Writes
DIR/results.json (peak_error_deg/rad[scenario][controller][axis] per fault window and their max,
iae[...][axis], chattering[...]: the explicit laws, as before; ``implicit`` holds the same keys for
the implicit laws, ``comparison`` the ratios implicit/explicit, ``indices`` both, ``sweep`` the
chattering against the control period), DIR/report.md and figures: attitude tracking, tracking
error and body rates (the paper's Figs. 2-3), the eight engine deflections, the control torques,
the deflection commands explicit vs implicit, adaptive-sta's estimates θ̂, d̂ around the fault
onsets, a chattering comparison and the control-period sweep.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

# A reproduction compares errors of 1e-5 rad on angles near 1.5 rad: float64 throughout.
jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).parent))
from _common import command, md_table, parse_args, period_axes, period_run, ratio, write_json  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.metrics import Chattering, ControlEffort, IntegralErrors, PeakError  # noqa: E402
from jaxsmc.reporting.plotting import new_figure, save  # noqa: E402
from jaxsmc.systems import launch_vehicle as lv  # noqa: E402
from jaxsmc.systems.launch_vehicle.engines import ENGINE_NAMES  # noqa: E402

SCENARIOS = {"lv-multi-fault": (20.0, 40.0), "lv-timevarying-fault": (20.0,)}
CLAIM = {"lv-multi-fault": 0.004, "lv-timevarying-fault": 0.003}
CONTROLLERS = ("adaptive-sta", "sta", "smc", "smc-bl")
DISCRETIZATIONS = ("explicit", "implicit")
AXES = ("roll", "yaw", "pitch")
WINDOW = 2.0
INDICES = ("iae", "ise", "itae", "itse")
#: The control-period sweep: fault-free flight of SWEEP_T s, chattering measured after SWEEP_FROM s.
SWEEP_MS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
SWEEP_T, SWEEP_FROM = 5.0, 1.0
#: Explicit chattering "appears" where the explicit command varies ≥ this many times as much as the
#: implicit one at the same period (the implicit command is chattering-free: its variation is the
#: manoeuvre's and the disturbance's).
CHATTER_RATIO = 10.0
#: The engines' slew-rate limit when `limit_engines=True` (20°/s), for scale.
RATE_LIMIT = float(np.deg2rad(20.0))


NOTES = """\
- In radians every controller meets the paper's bounds by a wide margin; in degrees none does, the
  paper's own law included (its roll error just after the 20 s faults is ≈ 0.0044° against 0.004°
  and ≈ 0.0057° against 0.003°). The paper's unit is probably the radian.
- The low peak errors of adaptive-sta and sta come with extreme chattering: with λ = 88 sampled at
  1 kHz the super-twisting loop settles into a two-step cycle (|s| ≈ (λ·dt/2)² ≈ 1.9e-3) and the
  equivalent deflection flips by several radians every millisecond (total variation ≈ 2.5e4 rad/s,
  all of the control energy above 10 Hz). No real engine follows that; with the ±10°, 20°/s engine
  limits switched on (`LVParams(limit_engines=True)`) adaptive-sta diverges (its implicit form
  with the reconstruction off, `--set gains.switching.observer=0`, keeps 0.0044° there). The
  paper shows no deflection plot.
- smc's roll error (≈ 2.5e-4 rad) is there before any fault: sampled sign switching, not the fault.
  smc-bl tracks to ≈ 1e-9 rad before the faults and chatters least, at the price of a larger
  error after them.
- The implicit discretisation removes the numerical chattering of the three sign-based laws: the
  command's total variation falls from ≈ 2.5e4 rad/s (adaptive-sta, sta) and ≈ 350 rad/s (smc) to
  ≈ 0.002-0.003 rad/s, smc-bl's. The peak errors fall too (adaptive-sta, §3.1: 7.7e-5 → 4.4e-7
  rad): the implicit super-twisting law cancels the perturbation it measured over the last
  samples instead of chattering around it. smc-bl does not chatter at 1 ms; its implicit form is
  a boundary layer ε + k dt thick, 1.05-1.5× less accurate.
- Under the explicit law adaptive-sta's θ̂ and d̂ drift on the chattering s from the start (yaw
  and pitch, before any fault); under the implicit law they stay ≈ 1e-6, because the law's
  reconstruction δ̂ takes the faults up within a few samples (figure *_adaptive_sta_estimates)."""


def metrics_for(onsets):
    return (
        IntegralErrors(),
        PeakError(windows=tuple((t, t + WINDOW) for t in onsets)),
        ControlEffort(),
        Chattering(cutoff=10.0),
    )


def run(name, controller, discretization, smoke):
    sc = js.scenarios.get(name, controller=controller, discretization=discretization)
    onsets = SCENARIOS[name]
    if smoke:  # the first fault only, and a short run around it
        sc = sc.replace(t_final=21.0)
        onsets = onsets[:1]
    # Log every step: the super-twisting laws chatter with a two-step period, which any even
    # decimation would alias into a spurious offset. sc.core(): both scenarios share one program
    # per controller and discretisation (only their leaves differ).
    return js.simulate(sc.core(), log_every=1, metrics=metrics_for(onsets)), onsets


def tv_per_second(u, t_final):
    """Total variation per second of a logged signal (rows in time), summed over its channels."""
    u = np.asarray(u, dtype=np.float64)
    return float(np.abs(np.diff(u, axis=0)).sum() / t_final)


def chattering_of(tr):
    t_final = float(tr.t[-1])
    return {
        # the applied equivalent deflection δ_f (streaming metric), as before
        "tv_rate_rad_per_s": float(np.sum(tr.metrics["tv_rate"])),
        "hf_share": float(np.mean(tr.metrics["hf_share"])),
        # the controller's command, before the engines and their faults
        "tv_command_rad_per_s": tv_per_second(tr.u_cmd, t_final),
        # the eight engines' applied deflections
        "tv_engines_rad_per_s": tv_per_second(tr.actuator.deflection, t_final),
    }


def peaks_of(tr, onsets):
    windows = np.asarray(tr.metrics["peak_windows"])  # (W, 3)
    per_axis = {}
    for j, ax_name in enumerate(AXES):
        d = {f"onset_{t0:g}s": float(windows[w, j]) for w, t0 in enumerate(onsets)}
        d["max"] = float(windows[:, j].max())
        per_axis[ax_name] = d
    return per_axis


def sweep(smoke, runs):
    """TV of the command per second and peak |e| over [SWEEP_FROM, SWEEP_T] s of fault-free
    flight, for each control period, controller and discretisation (RK4 at min(period, 1 ms)).

    ``runs``: the main runs of lv-multi-fault; a smoke run takes its single (1 ms) point from them
    (over its 21 s, the fault at 20 s included) instead of compiling more programs."""
    periods = (1.0,) if smoke else SWEEP_MS
    t_final = float(runs[CONTROLLERS[0]]["explicit"].t[-1]) if smoke else SWEEP_T
    out = {"periods_ms": list(periods), "t_final": t_final, "from": SWEEP_FROM}
    for key in ("tv_command_rad_per_s", "peak_error_rad", "failed"):
        out[key] = {c: {d: [] for d in DISCRETIZATIONS} for c in CONTROLLERS}
    for c in CONTROLLERS:
        for d in DISCRETIZATIONS:
            for ms in periods:
                tr = runs[c][d] if smoke else period_run("lv-multi-fault", c, d, t_final, ms)
                late = tr.t >= SWEEP_FROM
                out["tv_command_rad_per_s"][c][d].append(
                    tv_per_second(tr.u_cmd[late], t_final - SWEEP_FROM)
                )
                out["peak_error_rad"][c][d].append(float(np.abs(tr.e[late]).max()))
                out["failed"][c][d].append(bool(tr.failed))
    out["chatter_appears_ms"] = {}
    for c in CONTROLLERS:
        tv = out["tv_command_rad_per_s"][c]
        ratios = [ratio(e, i) for e, i in zip(tv["explicit"], tv["implicit"])]
        out.setdefault("tv_ratio", {})[c] = ratios
        chat = [r >= CHATTER_RATIO for r in ratios]
        # the shortest period from which on every longer swept period chatters
        first = next((k for k in range(len(periods)) if all(chat[k:])), None)
        out["chatter_appears_ms"][c] = None if first is None else periods[first]
    return out


def env(t, y, points=500):
    """(t, y) for a plot of at most 2·``points`` vertices: each block of samples is drawn as its
    minimum and maximum, so a chattering signal keeps its band (plain decimation would alias the
    two-step cycle into a false offset) and a 60 s run at 1 kHz renders in well under a second."""
    t, y = np.asarray(t), np.asarray(y)
    n = -(-t.size // points)
    if n <= 1:
        return t, y
    m = (t.size // n) * n
    blocks = y[:m].reshape(-1, n)
    return np.repeat(t[:m:n], 2), np.stack([blocks.min(axis=1), blocks.max(axis=1)], 1).ravel()


def figures(name, trs, onsets, out):
    files = []
    deg = np.rad2deg
    fig, axes = new_figure(3, 3, width=13, row_height=2.3)
    for j, ax_name in enumerate(AXES):
        first = next(iter(trs.values()))  # every run has the same command
        axes[j, 0].plot(*env(first.t, deg(first.r[:, j])), "k--", lw=1.2, label="command x1d")
        for c, tr in trs.items():
            axes[j, 0].plot(*env(tr.t, deg(tr.x[:, j])), lw=0.9, label=c)
            axes[j, 1].plot(*env(tr.t, deg(tr.e[:, j])), lw=0.9, label=c)
            axes[j, 2].plot(*env(tr.t, deg(tr.x[:, 3 + j])), lw=0.5, label=c)
        axes[j, 0].set_ylabel(f"{ax_name} [deg]")
        axes[j, 1].set_ylabel(f"{ax_name} error [deg]")
        axes[j, 2].set_ylabel(f"ω_{ax_name} [deg/s]")
        for t0 in onsets:
            for a in axes[j]:
                a.axvline(t0, color="grey", lw=0.6, ls=":")
    for a in axes.ravel():
        a.grid(alpha=0.3)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{name}: attitude tracking, tracking error, body rates (faults at dotted lines)")
    files.append(save(fig, out / f"{name}_tracking.png").name)

    fig, axes = new_figure(2, 2, width=12, row_height=2.6)
    for k, (c, tr) in enumerate(trs.items()):
        ax = axes[k // 2, k % 2]
        defl = deg(np.asarray(tr.actuator.deflection))
        for i, en in enumerate(ENGINE_NAMES):
            ax.plot(*env(tr.t, defl[:, i]), lw=0.8, ls="-" if i < 4 else "--", label=en)
        ax.set_title(c, fontsize=9)
        ax.set_ylabel("engine deflection [deg]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6, ncol=4)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    fig.suptitle(
        f"{name}: the eight engine deflections (boosters solid, cores dashed; faults included)"
    )
    files.append(save(fig, out / f"{name}_engines.png").name)

    fig, axes = new_figure(3, 1, width=10, row_height=2.2)
    b = np.asarray(lv.control_effectiveness(lv.LVParams()))
    for c, tr in trs.items():
        torque = tr.u * b[None, :]  # u = δ_f, the equivalent deflection the vehicle feels
        for j in range(3):
            axes[j, 0].plot(*env(tr.t, torque[:, j] / 1e6), lw=0.8, label=c)
    for j, ax_name in enumerate(AXES):
        axes[j, 0].set_ylabel(f"{ax_name} torque [MN·m]")
        axes[j, 0].grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{name}: control torques u = B δ_f")
    files.append(save(fig, out / f"{name}_torques.png").name)
    return files


def command_figure(name, runs, onsets, out):
    """The equivalent-deflection commands δ (rad) of each controller, explicit vs implicit: the
    whole flight (min/max bands of the samples, ``env``) and, sample by sample, 60 ms around the
    first fault."""
    fig, axes = new_figure(len(CONTROLLERS), 3, width=14, row_height=2.1, sharex=False)
    t0 = onsets[0]
    for k, c in enumerate(CONTROLLERS):
        exp, imp = runs[c]["explicit"], runs[c]["implicit"]
        for j, ax_name in enumerate(AXES):
            axes[k, 0].plot(*env(exp.t, exp.u_cmd[:, j]), lw=0.5, color=f"C{j}", label=ax_name)
            axes[k, 1].plot(*env(imp.t, imp.u_cmd[:, j]), lw=0.8, color=f"C{j}", label=ax_name)
        zoom = (exp.t >= t0 - 0.02) & (exp.t <= t0 + 0.04)
        for j in range(3):
            axes[k, 2].plot(exp.t[zoom], exp.u_cmd[zoom, j], ".:", ms=2, lw=0.5, color=f"C{j}")
            axes[k, 2].plot(imp.t[zoom], imp.u_cmd[zoom, j], "-", lw=1.4, color=f"C{j}")
        axes[k, 0].set_ylabel(f"{c}\nδ command [rad]")
        for a in axes[k]:
            a.grid(alpha=0.3)
        for a in axes[k, :2]:
            for t1 in onsets:
                a.axvline(t1, color="grey", lw=0.6, ls=":")
    axes[0, 0].set_title("explicit (the paper's sample and hold)", fontsize=9)
    axes[0, 1].set_title("implicit (backward Euler)", fontsize=9)
    axes[0, 2].set_title(
        f"{t0 - 0.02:g}-{t0 + 0.04:g} s: explicit dotted (each sample a dot), implicit solid",
        fontsize=9,
    )
    axes[0, 0].legend(fontsize=7, ncol=3)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    fig.suptitle(f"{name}: deflection commands, explicit vs implicit (faults at dotted lines)")
    return save(fig, out / f"{name}_commands.png").name


def estimates_figure(name, runs, onsets, out):
    """adaptive-sta's fault and disturbance estimates θ̂ (eq. 19) and d̂ (eq. 20) per axis around
    the fault onsets, explicit (left scale) vs implicit (right scale), and the implicit law's
    reconstructed perturbation δ̂ (``Trajectory.signals``)."""
    fig, axes = new_figure(3, 3, width=15, row_height=2.4)
    exp, imp = runs["adaptive-sta"]["explicit"], runs["adaptive-sta"]["implicit"]
    for j, ax_name in enumerate(AXES):
        for col, (key, label) in enumerate(
            (("theta_hat", f"θ̂ {ax_name} [rad]"), ("d_hat", f"d̂ {ax_name} [rad/s²]"))
        ):
            ax = axes[j, col]
            ax.plot(*env(exp.t, exp.signals[key][:, j]), "-", color="C0", lw=1, label="explicit")
            twin = ax.twinx()
            twin.plot(*env(imp.t, imp.signals[key][:, j]), "--", color="C1", lw=1.2)
            twin.tick_params(axis="y", colors="C1", labelsize=7)
            ax.plot([], [], "--", color="C1", label="implicit (right scale)")
            ax.set_ylabel(label)
        axes[j, 2].plot(*env(imp.t, imp.signals["delta_hat"][:, j]), color="C1", lw=1)
        axes[j, 2].set_ylabel(f"implicit δ̂ {ax_name} [rad/s²]")
        for a in axes[j]:
            a.grid(alpha=0.3)
            for t0 in onsets:
                a.axvline(t0, color="grey", lw=0.6, ls=":")
    axes[0, 0].legend(fontsize=7)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    fig.suptitle(
        f"{name}, adaptive-sta: bias estimate θ̂, disturbance estimate d̂ and the implicit law's "
        "reconstructed perturbation δ̂ (fault onsets dotted)"
    )
    return save(fig, out / f"{name}_adaptive_sta_estimates.png").name


def chattering_figure(chat, out):
    """Total variation per second of the command and of the applied engine deflections, each
    controller explicit vs implicit, per scenario (log scale)."""
    names = list(chat)
    fig, axes = new_figure(1, len(names), width=6 * len(names), row_height=3.4, sharex=False)
    w = 0.2
    for i, n in enumerate(names):
        ax = axes[0, i]
        x = np.arange(len(CONTROLLERS))
        bars = [
            (d, key, what)
            for d in DISCRETIZATIONS
            for key, what in (
                ("tv_command_rad_per_s", "command"),
                ("tv_engines_rad_per_s", "engines"),
            )
        ]
        for k, (d, key, what) in enumerate(bars):
            vals = [chat[n][d][c][key] for c in CONTROLLERS]
            ax.bar(x + (k - 1.5) * w, vals, w, label=f"{d}, {what}")
        ax.axhline(RATE_LIMIT, color="k", lw=0.8, ls="--", label="one engine's 20°/s")
        ax.set_xticks(x, CONTROLLERS, fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel("total variation per second [rad/s]")
        ax.set_title(n, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Chattering: total variation of the deflection command and of the eight engines")
    return save(fig, out / "chattering.png").name


def sweep_figure(sw, out):
    fig, axes = new_figure(1, 2, width=12, row_height=3.6, sharex=False)
    for k, c in enumerate(sw["tv_command_rad_per_s"]):
        for d, ls in zip(DISCRETIZATIONS, ("-o", "--s")):
            axes[0, 0].plot(
                sw["periods_ms"], sw["tv_command_rad_per_s"][c][d], ls, color=f"C{k}", ms=3,
                label=f"{c} {d}",
            )  # fmt: skip
            axes[0, 1].plot(
                sw["periods_ms"], sw["peak_error_rad"][c][d], ls, color=f"C{k}", ms=3,
                label=f"{c} {d}",
            )  # fmt: skip
    axes[0, 0].axhline(RATE_LIMIT, color="k", lw=0.8, ls=":", label="20°/s")
    period_axes(
        axes[0],
        sw["periods_ms"],
        ("TV of the δ command per second [rad/s]", "peak |attitude error| [rad]"),
    )
    axes[0, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(
        f"lv-multi-fault, fault-free {sw['from']:g}-{sw['t_final']:g} s: chattering and accuracy "
        "against the control period (solid explicit, dashed implicit)"
    )
    return save(fig, out / "control_period_sweep.png").name


def _below_claim(res, key: str) -> str:
    """The controllers (with their discretisation) whose peak error ``key`` ("peak_rad" or
    "peak_deg") is below the paper's bound in every scenario, or "none"."""
    names = [
        f"{c} ({disc})"
        for disc in DISCRETIZATIONS
        for c in CONTROLLERS
        if all(max(res[disc][key][n][c][a]["max"] for a in AXES) < CLAIM[n] for n in SCENARIOS)
    ]
    return ", ".join(names) or "none"


def main():
    args = parse_args(__doc__.splitlines()[0], "out/lv_faults")
    # res[disc][key][scenario][controller]
    res = {d: {"peak_deg": {}, "peak_rad": {}, "iae": {}, "chat": {}} for d in DISCRETIZATIONS}
    indices, figs, comparison = {}, {}, {}
    for name in SCENARIOS:
        runs = {}
        for c in CONTROLLERS:
            for d in DISCRETIZATIONS:
                tr, onsets = run(name, c, d, args.smoke)
                runs.setdefault(c, {})[d] = tr
                per_axis = peaks_of(tr, onsets)
                r = res[d]
                r["peak_rad"].setdefault(name, {})[c] = per_axis
                r["peak_deg"].setdefault(name, {})[c] = {
                    a: {k: float(np.rad2deg(v)) for k, v in p.items()} for a, p in per_axis.items()
                }
                r["iae"].setdefault(name, {})[c] = dict(zip(AXES, map(float, tr.metrics["iae"])))
                r["chat"].setdefault(name, {})[c] = chattering_of(tr)
                indices.setdefault(d, {}).setdefault(name, {})[c] = {
                    k: float(np.sum(tr.metrics[k])) for k in INDICES
                }
                if tr.failed:
                    print(f"warning: {name}/{c}/{d} diverged at step {tr.fail_step}")
        if name == "lv-multi-fault":
            sweep_runs = runs
        trs = {c: runs[c]["explicit"] for c in CONTROLLERS}  # the paper's figures: explicit
        figs[name] = figures(name, trs, onsets, args.out)
        figs[name].append(command_figure(name, runs, onsets, args.out))
        figs[name].append(estimates_figure(name, runs, onsets, args.out))
        comparison[name] = {}
        for c in CONTROLLERS:
            pe = max(res["explicit"]["peak_rad"][name][c][a]["max"] for a in AXES)
            pi = max(res["implicit"]["peak_rad"][name][c][a]["max"] for a in AXES)
            ce, ci = res["explicit"]["chat"][name][c], res["implicit"]["chat"][name][c]
            comparison[name][c] = {
                "peak_error_ratio": ratio(pi, pe),
                **{
                    f"{key}_ratio": ratio(ce[key], ci[key])
                    for key in ("tv_command_rad_per_s", "tv_rate_rad_per_s", "tv_engines_rad_per_s")
                },
            }
    chat_by = {name: {d: res[d]["chat"][name] for d in DISCRETIZATIONS} for name in SCENARIOS}
    chat_fig = chattering_figure(chat_by, args.out)
    sw = sweep(args.smoke, sweep_runs)
    sweep_fig = sweep_figure(sw, args.out)
    peak_deg, peak_rad = res["explicit"]["peak_deg"], res["explicit"]["peak_rad"]
    iae, chat = res["explicit"]["iae"], res["explicit"]["chat"]
    verdict = {}
    for name in SCENARIOS:
        worst = {c: max(peak_rad[name][c][a]["max"] for a in AXES) for c in CONTROLLERS}
        best_peak = min(worst, key=worst.get)
        best_chat = min(CONTROLLERS, key=lambda c: chat[name][c]["tv_rate_rad_per_s"])
        verdict[name] = {
            "lowest_peak_error": best_peak,
            "least_chattering": best_chat,
            "adaptive_sta_beats_all_on_peak": best_peak == "adaptive-sta",
            "adaptive_sta_beats_all_on_chattering": best_chat == "adaptive-sta",
        }
    write_json(
        args.out / "results.json",
        {
            "smoke": args.smoke,
            "window_s": WINDOW,
            "peak_error_deg": peak_deg,
            "peak_error_rad": peak_rad,
            "iae": iae,
            "chattering": chat,
            "verdict": verdict,
            "implicit": {
                "peak_error_deg": res["implicit"]["peak_deg"],
                "peak_error_rad": res["implicit"]["peak_rad"],
                "iae": res["implicit"]["iae"],
                "chattering": res["implicit"]["chat"],
            },
            "indices": indices,
            "comparison": comparison,
            "sweep": sw,
            "paper_claim": {
                k: f"tracking errors below {v} (unit not stated) at each fault"
                for k, v in CLAIM.items()
            },
        },
    )
    lines = [
        f"# Paper A: launch vehicle with actuator faults{' (smoke run)' if args.smoke else ''}",
        "",
        "**Conclusion.** Below the paper's bounds (0.004 in §3.1, 0.003 in §3.2) read in "
        f"radians: {_below_claim(res, 'peak_rad')}; read in degrees: "
        f"{_below_claim(res, 'peak_deg')}. Tables per scenario follow.",
        "",
        f"Peak |error| within {WINDOW:g} s after each fault onset, per axis (max over the "
        "windows). The paper claims errors below 0.004 (§3.1) and 0.003 (§3.2) without a unit; "
        "both readings are shown. Each controller runs in the paper's explicit (sample-and-hold) "
        "discretisation and in the implicit (backward Euler) one (docs/discretization.md).",
        "",
    ]
    for name in SCENARIOS:
        claim = CLAIM[name]
        rows = []
        for c in CONTROLLERS:
            for disc in DISCRETIZATIONS:
                d, r = res[disc]["peak_deg"][name][c], res[disc]["peak_rad"][name][c]
                ch = res[disc]["chat"][name][c]
                rows.append(
                    [
                        c,
                        disc,
                        *[d[a]["max"] for a in AXES],
                        *[r[a]["max"] for a in AXES],
                        "yes" if max(r[a]["max"] for a in AXES) < claim else "no",
                        "yes" if max(d[a]["max"] for a in AXES) < claim else "no",
                        ch["tv_command_rad_per_s"],
                        ch["tv_rate_rad_per_s"],
                        ch["tv_engines_rad_per_s"],
                        ch["hf_share"],
                    ]
                )
        lines += [
            f"## {name}",
            "",
            "TV: total variation per second of the δ command, of the applied equivalent "
            "deflection δ_f (after the faults) and of the eight engines' deflections; HF share: "
            "the applied δ_f's energy above 10 Hz.",
            "",
            md_table(
                [
                    "controller",
                    "discretisation",
                    "roll [deg]",
                    "yaw [deg]",
                    "pitch [deg]",
                    "roll [rad]",
                    "yaw [rad]",
                    "pitch [rad]",
                    f"< {claim} rad",
                    f"< {claim} deg",
                    "TV command [rad/s]",
                    "TV applied [rad/s]",
                    "TV engines [rad/s]",
                    "HF share",
                ],
                rows,
            ),
            "",
            "Indices (summed over the three axes), and implicit against explicit:",
            "",
            md_table(
                ["controller", "discretisation", *INDICES],
                [
                    [c, disc, *[indices[disc][name][c][k] for k in INDICES]]
                    for c in CONTROLLERS
                    for disc in DISCRETIZATIONS
                ],
            ),
            "",
            md_table(
                [
                    "controller",
                    "peak error implicit/explicit",
                    "TV command explicit/implicit",
                    "TV applied explicit/implicit",
                    "TV engines explicit/implicit",
                ],
                [
                    [
                        c,
                        comparison[name][c]["peak_error_ratio"],
                        comparison[name][c]["tv_command_rad_per_s_ratio"],
                        comparison[name][c]["tv_rate_rad_per_s_ratio"],
                        comparison[name][c]["tv_engines_rad_per_s_ratio"],
                    ]
                    for c in CONTROLLERS
                ],
            ),
            "",
        ]
        v = verdict[name]
        lines += [
            f"Explicit laws (the paper's): lowest peak error **{v['lowest_peak_error']}**; least "
            f"chattering (total variation): **{v['least_chattering']}**.",
            "",
        ]
        lines += [f"![{f}]({f})" for f in figs[name]] + [""]
    sweep_rows = []
    for c in sw["tv_command_rad_per_s"]:
        for d in DISCRETIZATIONS:
            sweep_rows.append([c, d, *sw["tv_command_rad_per_s"][c][d]])
        sweep_rows.append([c, "ratio", *sw["tv_ratio"][c]])
    lines += [
        "## Chattering",
        "",
        f"![chattering]({chat_fig})",
        "",
        "## Control-period sweep",
        "",
        f"Fault-free flight (lv-multi-fault before its first fault), {sw['t_final']:g} s, RK4 at "
        "min(period, 1 ms); total variation per second of the δ command over "
        f"[{sw['from']:g}, {sw['t_final']:g}] s [rad/s]. Explicit chattering is counted as present "
        f"where the explicit command varies ≥ {CHATTER_RATIO:g}× as much as the implicit one.",
        "",
        md_table(["controller", "", *[f"{p:g} ms" for p in sw["periods_ms"]]], sweep_rows),
        "",
        "Explicit chattering from the period on (at every longer swept period): "
        + ", ".join(
            f"{c}: {'none swept' if v is None else f'{v:g} ms'}"
            for c, v in sw["chatter_appears_ms"].items()
        )
        + f" (shortest swept: {sw['periods_ms'][0]:g} ms).",
        "",
        f"![sweep]({sweep_fig})",
        "",
        "## What matches the paper and what does not",
        "",
        NOTES,
        "",
    ]
    (args.out / "report.md").write_text("\n".join(lines))
    print(f"report: {args.out / 'report.md'}")


if __name__ == "__main__":
    command(main)
