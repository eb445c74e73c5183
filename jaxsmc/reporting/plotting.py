"""Figures (matplotlib only, imported lazily so `import jaxsmc` stays light and headless-safe)."""

from __future__ import annotations

import io
from pathlib import Path

from jaxsmc.storage import write_atomic

__all__ = ["plot_trajectory", "new_figure", "save", "check_format"]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


#: Resolution of every saved figure (dots per inch).
DPI = 130


def new_figure(rows: int, cols: int = 1, width: float = 8.0, row_height: float = 2.2, **kw):
    """A figure of ``rows`` × ``cols`` axes (always a 2-D array), ``row_height`` inches per row;
    ``kw`` goes to ``plt.subplots`` (x shared by default)."""
    plt = _plt()
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(width, row_height * rows + 0.6),
        squeeze=False,
        sharex=kw.pop("sharex", True),
        **kw,
    )
    return fig, axes


def check_format(path, what: str = "figure") -> None:
    """A ValueError naming ``what`` unless matplotlib writes ``path``'s suffix (png, pdf, svg,
    ...; none: png), so that a command refuses it before its run, not after."""
    from matplotlib.backend_bases import FigureCanvasBase

    suffix = Path(path).suffix.lstrip(".").lower()
    formats = FigureCanvasBase.get_supported_filetypes()
    if suffix and suffix not in formats:
        raise ValueError(
            f"{what} {path}: matplotlib writes no .{suffix} figure; use one of "
            f"{', '.join(sorted(formats))} (e.g. {Path(path).with_suffix('.png')})"
        )


def save(fig, path) -> Path:
    """Write ``fig`` to ``path`` atomically (folders created, tight layout, 130 dpi, the format
    of its suffix) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    image = io.BytesIO()  # rendered before the write, so that the file is whole or absent
    fig.savefig(image, dpi=DPI, format=path.suffix.lstrip(".").lower() or None)
    _plt().close(fig)
    return write_atomic(path, image.getvalue())


def plot_trajectory(tr, path, title: str | None = None) -> Path:
    """States, tracking errors and inputs of one run against time."""
    sc = tr.scenario
    names = sc.plant.state_names or tuple(f"x{i}" for i in range(tr.x.shape[1]))
    enames = sc.plant.error_names or tuple(f"e{i}" for i in range(tr.e.shape[1]))
    fig, axes = new_figure(3, 1, row_height=2.4)
    ax = axes[0, 0]
    for i, n in enumerate(names):
        ax.plot(tr.t, tr.x[:, i], label=n, lw=1)
    ax.set_ylabel("state")
    ax.legend(ncol=4, fontsize=7, loc="upper right")
    ax = axes[1, 0]
    for i, n in enumerate(enames):
        ax.plot(tr.t, tr.e[:, i], label=n, lw=1)
    ax.set_ylabel("tracking error")
    ax.legend(ncol=4, fontsize=7, loc="upper right")
    ax = axes[2, 0]
    for i in range(tr.u.shape[1]):
        ax.step(tr.t, tr.u[:, i], where="post", label=f"u{i + 1}", lw=1)
    ax.set_ylabel("input u")
    ax.set_xlabel("time [s]")
    ax.legend(ncol=4, fontsize=7, loc="upper right")
    for a in axes[:, 0]:
        a.grid(alpha=0.3)
    fig.suptitle(
        title
        or f"{sc.name} / {sc.controller.name}"
        + (f" (diverged at step {tr.fail_step})" if tr.failed else "")
    )
    return save(fig, path)
