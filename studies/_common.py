"""Shared plumbing of the study scripts: arguments, output folder, JSON and Markdown writing."""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from jaxsmc.cpu import use_cpu_cores

#: The output folder ``parse_args`` created (None: it existed), removed by ``command`` if a refused
#: input leaves it empty.
_CREATED: list[Path] = []


def parse_args(
    description: str, default_out: str, extra=None, smoke_sets: tuple = ()
) -> argparse.Namespace:
    """The study's arguments. ``smoke_sets``: the options ``--smoke`` sets itself (sizes), which
    are refused beside it rather than silently replaced."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument(
        "--smoke", action="store_true", help="tiny sizes, runs in seconds (used by tests)"
    )
    p.add_argument(
        "--out",
        default=None,
        help=f"output folder (default {default_out}; {default_out}-smoke with --smoke, so that "
        "a quick check never replaces a full-size result)",
    )
    if extra is not None:
        extra(p)
    args = p.parse_args()
    given = [d for d in smoke_sets if getattr(args, d) != p.get_default(d)]
    if args.smoke and given:
        flag = "--" + given[0].replace("_", "-")
        p.error(f"--smoke sets {flag} itself; give one or the other")
    use_cpu_cores()  # every core for the batches; results do not depend on the device count
    args.out = out_folder(args.out, default_out, args.smoke)
    return args


def out_folder(out, default_out: str, smoke: bool) -> Path:
    """``--out`` (default: ``default_out``, or ``default_out-smoke`` with ``--smoke``), created."""
    out = Path(out if out is not None else default_out + ("-smoke" if smoke else ""))
    if not out.exists():
        _CREATED.append(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def command(main) -> None:
    """``main()`` as a command: a refused input (ValueError) is one line on stderr and exit code
    2, not a traceback; an output folder made for the run and still empty is removed."""
    try:
        code = main()
    except ValueError as err:
        print(f"{Path(sys.argv[0]).name}: error: {err}", file=sys.stderr)
        for out in _CREATED:
            if out.is_dir() and not any(out.iterdir()):
                out.rmdir()
        sys.exit(2)
    sys.exit(code or 0)


def jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)):
        return jsonable(obj.tolist()) if np.ndim(obj) else obj.item()
    return obj


def write_json(path: Path, data: dict) -> Path:
    data = {"generated": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.platform(), **data}
    path.write_text(json.dumps(jsonable(data), indent=2))
    return path


def md_table(header: list[str], rows: list[list]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def period_run(name: str, controller: str, discretization: str, t_final: float, period_ms: float):
    """One rollout of scenario ``name`` with the control period ``period_ms`` (RK4 at
    min(period, 1 ms)), logged every control sample, IAE the only metric: a point of the
    control-period sweeps of the paper A and D studies."""
    import jaxsmc as js
    from jaxsmc.metrics import IntegralErrors

    h = period_ms * 1e-3
    sc = js.scenarios.get(
        name,
        controller=controller,
        discretization=discretization,
        t_final=t_final,
        dt=min(h, 1e-3),
        control_dt=h,
    )
    return js.simulate(sc.core(), log_every=sc.steps_per_control, metrics=(IntegralErrors(),))


def period_axes(axes, periods_ms, labels) -> None:
    """Log-log axes of a control-period sweep: one per label, ticks at the periods swept."""
    for ax, lab in zip(axes, labels):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(periods_ms, [f"{p:g}" for p in periods_ms])
        ax.minorticks_off()
        ax.set_xlabel("control period [ms]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")


def ratio(a, b):
    """a / b, and ∞ when b is not positive."""
    return a / b if b > 0 else float("inf")
