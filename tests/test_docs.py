"""The generated documentation is up to date: notebooks/*.ipynb against their jupytext sources
notebooks/*.py (``make notebooks``), docs/api.md against the docstrings (``make api``), and no new
public name without a docstring; and the user docs (README.md, docs/ but docs/devlog/ and the
generated docs/api.md) say what is: table cells of one short line, no dated or development-round
history. Nothing is executed here beyond imports."""

import difflib
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
SOURCES = sorted(p.name for p in NOTEBOOKS.glob("*.py"))

#: Public functions, classes and modules that have no docstring yet (``python tools/gen_api.py
#: --undocumented``). A new public name must come with one; when one of these gets its docstring,
#: delete it here (the test says which).
KNOWN_UNDOCUMENTED: set[str] = set()


def _cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source) for c in nb.cells]


def test_every_notebook_source_has_its_ipynb():
    have = {p.stem for p in NOTEBOOKS.glob("*.ipynb")}
    want = {Path(n).stem for n in SOURCES}
    assert not want - have, f"no .ipynb for {sorted(want - have)}: run `make notebooks`"
    assert not have - want, f"a .ipynb without its .py source: {sorted(have - want)}"


@pytest.mark.parametrize("name", SOURCES)
def test_ipynb_is_up_to_date_with_its_source(name):
    """The .ipynb has the cells jupytext reads from the .py, each code cell executed (outputs of
    ``make notebooks``), none failed."""
    import jupytext
    import nbformat

    py = NOTEBOOKS / name
    ipynb = py.with_suffix(".ipynb")
    if not ipynb.exists():
        pytest.fail(f"{ipynb.name} is missing: run `make notebooks`")
    want = _cells(jupytext.read(py))
    nb = nbformat.read(ipynb, as_version=4)
    have = _cells(nb)
    if have != want:
        diff = difflib.unified_diff(
            [f"[{t}] {line}" for t, s in have for line in s.splitlines()],
            [f"[{t}] {line}" for t, s in want for line in s.splitlines()],
            f"notebooks/{ipynb.name}",
            f"notebooks/{name}",
            lineterm="",
            n=1,
        )
        pytest.fail(
            f"{ipynb.name} is out of date with {name}: run `make notebooks`\n"
            + "\n".join(list(diff)[:40])
        )
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code" or not cell.source.strip():
            continue
        assert cell.get("execution_count") is not None, (
            f"{ipynb.name}: cell {i} was not executed: run `make notebooks`"
        )
        errors = [o for o in cell.outputs if o.get("output_type") == "error"]
        assert not errors, f"{ipynb.name}: cell {i} failed: {errors[0].get('ename')}"


def _gen_api():
    spec = importlib.util.spec_from_file_location("gen_api", ROOT / "tools" / "gen_api.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod.render()


@pytest.fixture(scope="module")
def api():
    return _gen_api()


def test_api_md_is_up_to_date(api):
    path = ROOT / "docs" / "api.md"
    assert path.exists(), "docs/api.md is missing: run `make api`"
    current = path.read_text(encoding="utf-8")
    if current != api.markdown:
        diff = difflib.unified_diff(
            current.splitlines(), api.markdown.splitlines(), "docs/api.md", "generated", n=1
        )
        pytest.fail("docs/api.md is out of date: run `make api`\n" + "\n".join(list(diff)[:60]))


def test_public_names_have_docstrings(api):
    missing = set(api.undocumented)
    new = sorted(missing - KNOWN_UNDOCUMENTED)
    assert not new, f"public names without a docstring (write one): {new}"
    fixed = sorted(KNOWN_UNDOCUMENTED - missing)
    assert not fixed, (
        f"these have a docstring now (or are gone): delete them from KNOWN_UNDOCUMENTED in "
        f"tests/test_docs.py: {fixed}"
    )


# The user docs say what is: the current facts, the method and the causes. How the project came
# to be (development rounds, which machine ran when, dated fixes) lives in docs/devlog/; docs/api.md
# is generated from the docstrings.
DEVLOG = ROOT / "docs" / "devlog"
USER_DOCS = [ROOT / "README.md"] + sorted(
    p
    for p in (ROOT / "docs").rglob("*.md")
    if DEVLOG not in p.parents and p != ROOT / "docs" / "api.md"
)
MAX_CELL = 200

#: Phrases that tell history rather than what is. A link to the devlog is fine (DEVLOG_LINK).
HISTORY = re.compile(
    r"\b20\d\d-\d\d-\d\d\b"  # a date: a dated fix or a dated measurement
    r"|\bround \d"  # a development round ("round 3"); "3 paired rounds", "--rounds 3": a method
    r"|\bsession ?\d|\b(?:this|earlier|previous|last) session\b"  # a development session
    r"|\b(?:earlier|previous|first) (?:round|sweep|host)\b|\b(?:another|earlier) host\b"
    r"|\b(?:was|were) fixed\b|\b(?:before|after|since) (?:the|that) fix\b"
    r"|\b(?:not|was|were) lent\b|\bwhich machine\b",
    re.IGNORECASE,
)
DEVLOG_LINK = re.compile(r"\(?(?:\.\./)?(?:docs/)?devlog/[\w./-]*\)?")

#: Lines of the user docs where a match of HISTORY is a fact, not history: (file, text on the
#: line, reason). Empty today; an entry needs its reason.
HISTORY_ALLOWED: list[tuple[str, str, str]] = []


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _table_rows(text: str):
    """(line number, cells) of every Markdown table row outside code fences, the separator rows
    left out; cells are split on every '|' not escaped by a backslash (GitHub's rule, code spans
    included)."""
    fence = False
    for lineno, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            fence = not fence
            continue
        if fence or not line.lstrip().startswith("|"):
            continue
        cells, cell, prev = [], "", ""
        for ch in line.strip():
            if ch == "|" and prev != "\\":
                cells.append(cell)
                cell = ""
            else:
                cell += ch
            prev = ch
        cells.append(cell)
        cells = [c.strip() for c in cells[1:]]  # before the leading '|': nothing
        if cells and not cells[-1]:  # after the closing '|'
            cells.pop()
        if cells and all(re.fullmatch(r":?-{3,}:?", c) for c in cells):
            continue
        yield lineno, cells


def test_user_docs_are_found():
    names = {_rel(p) for p in USER_DOCS}
    assert {"README.md", "docs/performance.md", "docs/robustness.md"} <= names
    assert "docs/api.md" not in names
    assert not any(n.startswith("docs/devlog/") for n in names)


@pytest.mark.parametrize("path", USER_DOCS, ids=_rel)
def test_table_cells_are_short(path):
    """One short line per table cell; caveats go under the table, as prose or footnotes."""
    long = [
        f"{_rel(path)}:{lineno}: a cell of {len(cell)} characters (at most {MAX_CELL}): "
        f"{cell[:60]}..."
        for lineno, cells in _table_rows(path.read_text(encoding="utf-8"))
        for cell in cells
        if len(cell) > MAX_CELL
    ]
    assert not long, "\n".join(long)


@pytest.mark.parametrize("path", USER_DOCS, ids=_rel)
def test_user_docs_tell_no_history(path):
    """No development rounds, host history or dated fixes: they belong to docs/devlog/."""
    rel = _rel(path)
    found = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        for m in HISTORY.finditer(DEVLOG_LINK.sub("", line)):
            if any(f == rel and t in line for f, t, _ in HISTORY_ALLOWED):
                continue
            found.append(f"{rel}:{lineno}: {m.group(0)!r} in: {line.strip()[:100]}")
    assert not found, "history in the user docs (move it to docs/devlog/):\n" + "\n".join(found)


def test_table_rows_split_as_markdown_does():
    rows = list(_table_rows("| a | b \\| c | `x \\| y` |\n|---|:---:|---|\n| 1 | 2 | 3 |\n"))
    assert rows == [(1, ["a", "b \\| c", "`x \\| y`"]), (3, ["1", "2", "3"])]
    assert list(_table_rows("```\n| not | a table |\n```\n| a | `b | c` |\n")) == [
        (4, ["a", "`b", "c`"])
    ]


def test_history_phrases_are_told_from_method():
    told = [
        "the float32 fix of 2026-12-21",
        "in round 3 of issue 15",
        "3.7 min on 2 cores (session 17)",
        "Session 16's three speed changes",
        "over the nine measurements of this session",
        "12.8 min on an earlier host and code",
        "No GPU was lent, so `--gpu` never ran",
        "that bug was fixed",
        "before the fix, float32 V froze",
    ]
    method = [
        "medians of 3 paired rounds",
        "`jaxsmc bench --quick --rounds 3`",
        "results copied to the host",
        "the A/B measurements are in [`devlog/2026-12-24-docs-history.md`](devlog/x.md)",
        "Betts (2010, §6.1)",
        "`docs/performance/bench_perf2_session17.json`",
    ]
    assert all(HISTORY.search(DEVLOG_LINK.sub("", t)) for t in told)
    assert not [t for t in method if HISTORY.search(DEVLOG_LINK.sub("", t))]
