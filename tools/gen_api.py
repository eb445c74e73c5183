"""Write docs/api.md, the API reference, from the docstrings of jaxsmc's public names.

    python tools/gen_api.py                 # (re)write docs/api.md (what `make api` runs)
    python tools/gen_api.py --check         # exit 1 if docs/api.md is not what this writes now
    python tools/gen_api.py --undocumented  # the public functions and classes with no docstring

The public names are ``jaxsmc.__all__`` and the ``__all__`` of every module of the package (the
command line, ``jaxsmc.cli``, is documented by ``jaxsmc --help``). Each function and class is shown
with its signature and the first paragraph of its docstring (where the paper's equation is
usually named), each class with its public methods and properties, and each constant with its type,
its value when short, and its ``#:`` comment. A name is described once, in the module that defines
it (and in the ``jaxsmc`` section for the top-level names); a module that re-exports it points
there. Only imports run: nothing is computed.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import pkgutil
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "api.md"

#: Sections in this order (then any other module of the package, sorted).
GROUPS = (
    "jaxsmc",
    "jaxsmc.pytree",
    "jaxsmc.stats",
    "jaxsmc.storage",
    "jaxsmc.paths",
    "jaxsmc.cpu",
    "jaxsmc.sim",
    "jaxsmc.metrics",
    "jaxsmc.controllers",
    "jaxsmc.systems",
    "jaxsmc.gains",
    "jaxsmc.scenarios",
    "jaxsmc.analysis",
    "jaxsmc.reporting",
    "jaxsmc.study",
)
#: Modules left out: documented elsewhere.
SKIP = ("jaxsmc.cli",)

_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_MAX_VALUE = 80  # longer constant values are shown by type (and shape) only


class _Raw:
    """Shows a string as-is inside an ``inspect.Signature`` (no quotes)."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _modules() -> list[str]:
    import jaxsmc

    names = ["jaxsmc"] + [
        m.name
        for m in pkgutil.walk_packages(jaxsmc.__path__, "jaxsmc.")
        if not any(part.startswith("_") for part in m.name.split("."))
        and not any(m.name == s or m.name.startswith(s + ".") for s in SKIP)
    ]

    def order(name: str):
        for i, g in enumerate(GROUPS):
            if name == g or (g != "jaxsmc" and name.startswith(g + ".")):
                return (i, name)
        return (len(GROUPS), name)

    return sorted(names, key=order)


def _doc(obj) -> str | None:
    """``obj``'s own docstring, cleaned; None when it has none (an inherited docstring or the one
    ``dataclasses`` writes, ``Name(field, ...)``, does not count)."""
    if inspect.isclass(obj):
        doc = obj.__dict__.get("__doc__")
        if doc and re.match(rf"{re.escape(obj.__name__)}\(.*\)$", doc.strip(), re.S):
            doc = None  # written by @dataclass or namedtuple
    elif isinstance(obj, property):
        doc = obj.__doc__
    else:
        doc = getattr(obj, "__doc__", None)
    return inspect.cleandoc(doc) if isinstance(doc, str) and doc.strip() else None


def _first_paragraph(doc: str | None) -> str:
    if not doc:
        return "*(no docstring)*"
    return re.split(r"\n\s*\n", doc, maxsplit=1)[0].strip()


def _show(value) -> str:
    """``repr(value)`` without what changes from run to run (addresses) or reads badly."""
    if value is dataclasses.MISSING:
        return "dataclasses.MISSING"
    if inspect.isclass(value) or inspect.isroutine(value):
        module = getattr(value, "__module__", "") or ""
        name = getattr(value, "__qualname__", getattr(value, "__name__", repr(value)))
        return name if module in ("builtins", "") else f"{module}.{name}"
    return _ADDRESS.sub("", repr(value))


def _wrap(head: str, sig: inspect.Signature, width: int = 100) -> str:
    """``head(sig)`` on one line, or one parameter a line when longer than ``width``."""
    one = f"{head}{sig}"
    if len(one) <= width:
        return one
    params = str(sig.replace(return_annotation=inspect.Signature.empty))[1:-1]
    parts, depth, cur = [], 0, ""
    for ch in params:  # split on the top-level commas only
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    parts.append(cur.strip())
    ret = ""
    if sig.return_annotation is not inspect.Signature.empty:
        ret = f" -> {sig.return_annotation!r}"
    return f"{head}(\n" + "".join(f"    {p},\n" for p in parts if p) + f"){ret}"


def _signature(obj, drop_first: bool = False, head: str = "") -> str:
    """``head`` and ``obj``'s signature, annotations shown as written; for a class without one of
    its own (an exception), its bases."""
    if inspect.isclass(obj):
        init = obj.__dict__.get("__init__")
        if init is None and not dataclasses.is_dataclass(obj):
            bases = ", ".join(_show(b) for b in obj.__bases__ if b is not object)
            return f"{head}({bases})" if bases else head
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return f"{head}(...)"
    params = []
    for i, p in enumerate(sig.parameters.values()):
        if drop_first and i == 0 and p.name in ("self", "cls"):
            continue
        changes = {}
        if p.annotation is not inspect.Parameter.empty:
            a = p.annotation
            changes["annotation"] = _Raw(a if isinstance(a, str) else inspect.formatannotation(a))
        if p.default is not inspect.Parameter.empty:
            changes["default"] = _Raw(_show(p.default))
        params.append(p.replace(**changes))
    ret = sig.return_annotation
    if inspect.isclass(obj) or ret is inspect.Signature.empty:
        ret = inspect.Signature.empty  # a class's "-> None" says nothing
    else:
        ret = _Raw(ret if isinstance(ret, str) else inspect.formatannotation(ret))
    return _wrap(head, sig.replace(parameters=params, return_annotation=ret))


def _is_function(obj) -> bool:
    return inspect.isroutine(obj) or (callable(obj) and hasattr(obj, "__wrapped__"))


def _kind(obj) -> str:
    if inspect.ismodule(obj):
        return "module"
    if inspect.isclass(obj):
        return "class"
    if _is_function(obj):
        return "function"
    return "constant"


def _comments(module) -> dict[str, str]:
    """The ``#:`` comment block right above each top-level assignment of ``module``."""
    try:
        lines = inspect.getsource(module).splitlines()
    except (OSError, TypeError):
        return {}
    out, block = {}, []
    for line in lines:
        if line.startswith("#:"):
            block.append(line[2:].strip())
            continue
        m = re.match(r"([A-Za-z_]\w*)\s*(?::[^=]+)?=", line)
        if m and block:
            out[m.group(1)] = " ".join(block)
        block = []
    return out


def _value(obj) -> str:
    if isinstance(obj, (set, frozenset)):
        obj = sorted(obj, key=repr)
    if isinstance(obj, Path):
        try:
            return f"`{obj.relative_to(ROOT).as_posix()}`"
        except ValueError:
            return f"`{obj.name}`"
    shape = getattr(obj, "shape", None)
    if shape is not None and getattr(obj, "dtype", None) is not None and len(shape):
        return f"array of shape {tuple(shape)}"
    text = _show(obj)
    if len(text) > _MAX_VALUE or "<" in text or "\n" in text:
        return ""
    return f"`{text}`"


def _anchor(module: str) -> str:
    """The anchor GitHub gives the heading ``## `module```."""
    return re.sub(r"[^\w\- ]", "", module.lower()).replace(" ", "-")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


@dataclasses.dataclass
class Api:
    markdown: str
    undocumented: list[str]


def _class_members(cls) -> list[str]:
    out = []
    for name, member in cls.__dict__.items():
        if name.startswith("_"):
            continue
        if isinstance(member, property):
            out.append(f"- `{name}` (property): {_first_paragraph(_doc(member))}")
            continue
        if isinstance(member, (staticmethod, classmethod)):
            func = member.__func__
            shown = getattr(cls, name)  # bound for a classmethod: no cls
            sig = _signature(shown, head=name)
        elif inspect.isfunction(member):
            func = member
            sig = _signature(member, drop_first=True, head=name)
        else:
            continue
        sig = re.sub(r"\(\n\s*", "(", sig).replace(",\n)", ")")
        sig = re.sub(r",\n\s*", ", ", sig)
        out.append(f"- `{sig}`: {_first_paragraph(_doc(func))}")
    return [line.replace("\n", " ") for line in out]


def render() -> Api:
    """The text of docs/api.md and the public functions/classes/modules with no docstring."""
    modules = _modules()
    imported = {name: importlib.import_module(name) for name in modules}
    public = {name: list(getattr(mod, "__all__", ())) for name, mod in imported.items()}
    undocumented: list[str] = []

    toc, body = [], []
    for name in modules:
        mod = imported[name]
        mod_doc = _doc(mod)
        if mod_doc is None:
            undocumented.append(f"{name} (module)")
        names = public[name]
        if not names and not mod_doc:
            continue
        toc.append(f"- [`{name}`](#{_anchor(name)})")
        # A package that only describes its modules: its whole docstring (the map of them).
        intro = mod_doc if not names and mod_doc else _first_paragraph(mod_doc)
        body += [f"## `{name}`", "", intro, ""]
        comments = _comments(mod)
        constants = []
        for pub in names:
            obj = getattr(mod, pub)
            kind = _kind(obj)
            if kind == "constant":
                comment = comments.get(pub, "")
                constants.append((pub, type(obj).__name__, _value(obj), comment))
                continue
            if kind == "module":
                target = obj.__name__
                body += [f"### `{pub}`", "", f"Module [`{target}`](#{_anchor(target)}).", ""]
                continue
            home = getattr(obj, "__module__", name)
            qual = f"{home}.{pub}"
            if name not in ("jaxsmc", home) and pub in public.get(home, ()):
                body += [f"- `{pub}`: see [`{home}`](#{_anchor(home)})", ""]
                continue
            doc = _doc(obj)
            if doc is None and qual not in undocumented:
                undocumented.append(qual)
            prefix = "class " if kind == "class" else ""
            where = "" if home == name else f" (from `{home}`)"
            body += [
                f"### `{pub}`{where}",
                "",
                "```python",
                _signature(obj, head=f"{prefix}{pub}"),
                "```",
                "",
                _first_paragraph(doc),
                "",
            ]
            if kind == "class":
                members = _class_members(obj)
                if members:
                    body += members + [""]
        if constants:
            body += ["| constant | type | value | meaning |", "|---|---|---|---|"]
            body += [f"| `{n}` | {t} | {_cell(v)} | {_cell(c)} |" for n, t, v, c in constants]
            body.append("")

    head = [
        "# API reference",
        "",
        "Generated by `tools/gen_api.py` from the docstrings (`make api`; `tests/test_docs.py` "
        "fails when this file is out of date). Each entry: the signature and the first "
        "paragraph of the docstring; the rest is in the source. The command line is described "
        "by `jaxsmc --help` and `jaxsmc <command> --help`.",
        "",
        *toc,
        "",
    ]
    text = "\n".join(head + body).rstrip() + "\n"
    return Api(text, undocumented)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--check", action="store_true", help="exit 1 if docs/api.md is out of date")
    g.add_argument(
        "--undocumented", action="store_true", help="print the public names with no docstring"
    )
    args = ap.parse_args(argv)
    api = render()
    if args.undocumented:
        print("\n".join(api.undocumented))
        return 0
    if args.check:
        current = OUT.read_text(encoding="utf-8") if OUT.exists() else ""
        if current != api.markdown:
            print(f"{OUT.relative_to(ROOT)} is out of date: run `make api`", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(api.markdown, encoding="utf-8")
    print(f"wrote {OUT.relative_to(ROOT)} ({len(api.markdown) // 1024} KiB)")
    if api.undocumented:
        print(f"{len(api.undocumented)} public names have no docstring (--undocumented)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
