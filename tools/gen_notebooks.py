"""Regenerate notebooks/*.ipynb from their jupytext sources notebooks/*.py, with outputs.

    python tools/gen_notebooks.py            # every notebook (what `make notebooks` runs)
    python tools/gen_notebooks.py flexarm    # only notebooks/flexarm.ipynb

The .py (jupytext percent format) is the source; the .ipynb is its pair with the outputs of the
full-size run, so a code host shows the results and figures the notebook's text discusses
without running anything. ``--smoke`` executes at smoke size (``JAXSMC_SMOKE=1``, seconds per
notebook) instead: for a quick check of a change, not for committing.
Each notebook is executed by nbclient in a fresh kernel whose working directory is a temporary
folder (whatever a notebook writes there is discarded). The result is written deterministically:
no execution timestamps, cell ids derived from the cell sources, memory addresses removed from
text outputs, so a rerun without changes gives the same file (the numbers are float64/float32
results of the same program on the same machine; another CPU or library version may change the
last digits and the PNG bytes).

``tests/test_docs.py`` fails when an .ipynb's cells differ from what jupytext reads from its .py
(without executing anything): run this script after editing a notebook.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"

# "<matplotlib.lines.Line2D at 0x7f...>" -> "<matplotlib.lines.Line2D>"
_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_VOLATILE_CELL_METADATA = ("execution", "ExecuteTime", "collapsed", "scrolled")


def _cell_ids(nb) -> None:
    """Stable cell ids: a hash of the cell's source (numbered when two sources are equal)."""
    seen: dict[str, int] = {}
    for cell in nb.cells:
        h = hashlib.sha1(f"{cell.cell_type}\n{cell.source}".encode()).hexdigest()[:12]
        seen[h] = seen.get(h, 0) + 1
        cell["id"] = h if seen[h] == 1 else f"{h}-{seen[h]}"


def _clean_text(text):
    if isinstance(text, list):
        text = "".join(text)
    return _ADDRESS.sub("", text)


def _strip(nb) -> None:
    """Remove what changes from one run to the next without a change in the notebook."""
    nb.metadata.pop("widgets", None)
    nb.metadata.pop("papermill", None)
    nb.metadata.get("language_info", {}).pop("version", None)  # the patch release of Python
    nb.metadata.setdefault("jupytext", {})["formats"] = "ipynb,py:percent"
    for cell in nb.cells:
        for key in _VOLATILE_CELL_METADATA:
            cell.metadata.pop(key, None)
        if cell.cell_type != "code":
            continue
        for out in cell.outputs:
            if out.get("output_type") == "stream":
                out["text"] = _clean_text(out["text"])
            elif "text/plain" in out.get("data", {}):
                out["data"]["text/plain"] = _clean_text(out["data"]["text/plain"])
    _cell_ids(nb)


def build(py: Path, timeout: int = 900, smoke: bool = False):
    """The executed, cleaned notebook of the jupytext source ``py`` (full size, or smoke size)."""
    import jupytext
    import nbclient

    nb = jupytext.read(py)
    nb.nbformat, nb.nbformat_minor = 4, 5
    # the kernel inherits this process's environment
    if smoke:
        os.environ["JAXSMC_SMOKE"] = "1"
    else:
        os.environ.pop("JAXSMC_SMOKE", None)
    os.environ.setdefault("PYTHONHASHSEED", "0")
    with tempfile.TemporaryDirectory(prefix=f"nb_{py.stem}_") as tmp:
        client = nbclient.NotebookClient(
            nb,
            timeout=timeout,
            kernel_name="python3",
            record_timing=False,
            allow_errors=False,
            resources={"metadata": {"path": tmp}},
        )
        client.execute()
    _strip(nb)
    return nb


def write(nb, path: Path) -> None:
    import nbformat

    nbformat.validate(nb)
    text = nbformat.writes(nb)
    path.write_text(text if text.endswith("\n") else text + "\n", encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "names",
        nargs="*",
        help="notebook names (flexarm, notebooks/flexarm.py, ...); default: every notebooks/*.py",
    )
    ap.add_argument(
        "--timeout", type=int, default=900, help="seconds per cell before giving up (default 900)"
    )
    ap.add_argument(
        "--smoke",
        action="store_true",
        help="execute at smoke size (JAXSMC_SMOKE=1): a quick check, not outputs to commit",
    )
    args = ap.parse_args(argv)
    if args.names:
        sources = [NOTEBOOKS / f"{Path(n).stem}.py" for n in args.names]
    else:
        sources = sorted(NOTEBOOKS.glob("*.py"))
    missing = [str(p) for p in sources if not p.is_file()]
    if missing:
        print(f"no such notebook source: {', '.join(missing)}", file=sys.stderr)
        return 2
    total = time.perf_counter()
    for py in sources:
        t0 = time.perf_counter()
        out = py.with_suffix(".ipynb")
        write(build(py, timeout=args.timeout, smoke=args.smoke), out)
        size = out.stat().st_size / 1024
        print(f"{out.relative_to(ROOT)}: {size:.0f} KiB, {time.perf_counter() - t0:.0f} s")
    print(f"{len(sources)} notebooks in {time.perf_counter() - total:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
