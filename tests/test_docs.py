"""The docs cannot drift from the code: api.md's signatures, names and option table are checked against the
objects, the examples in the docs and docstrings run as doctests, the command line's model choices come from
the model's tables, docs/architecture.md names every module that exists and no other, and no file cites a
document that is not in the repository."""
from __future__ import annotations

import ast
import doctest
import importlib
import inspect
import pkgutil
import re
import subprocess
from pathlib import Path

import pytest

import autopilot_bridge
import heli_sitl
from heli_sitl.cli import build_parser
from heli_sitl.model import CHOICES, SimOptions

REPO = Path(__file__).resolve().parent.parent
API = REPO / "docs" / "api.md"
ARCHITECTURE = REPO / "docs" / "architecture.md"

SPAN = re.compile(r"`([^`\n]+)`")
SIGNATURE = re.compile(r"^([A-Za-z_][\w.]*)\((.*)\)(?: -> (.+))?$")
SECTION_MODULE = re.compile(r"^#+ .* — `([\w.]+)`")
MODULE_PATH = re.compile(r"\b((?:heli_sitl|autopilot_bridge)(?:/\w+)*\.py)\b")


def _resolve(dotted: str, module=None):
    """``heli_sitl.x.y`` (longest importable module prefix, then attributes) or ``a.b`` inside ``module``.
    Returns (object, owner class or None)."""
    parts = dotted.split(".")
    if module is None or parts[0] in ("heli_sitl", "autopilot_bridge"):
        for k in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:k]))
            except ModuleNotFoundError:
                continue
            rest = parts[k:]
            break
        else:
            raise AssertionError(f"{dotted}: no such module")
    else:
        obj, rest = module, parts
    owner = None
    for name in rest:
        owner = obj if inspect.isclass(obj) else None
        assert hasattr(obj, name), f"{dotted}: {obj!r} has no attribute {name!r}"
        obj = getattr(obj, name)
    return obj, owner


def _api_spans():
    """(span, module of its section or None) for every code span of api.md outside code blocks."""
    module, in_block = None, False
    for line in API.read_text().splitlines():
        if line.startswith("```"):
            in_block = not in_block
            continue
        if in_block:
            continue
        if line.startswith("#"):
            m = SECTION_MODULE.match(line)
            module = None
            if m:
                obj, _ = _resolve(m.group(1))
                module = obj if inspect.ismodule(obj) else inspect.getmodule(obj)
        for s in SPAN.findall(line):
            yield s, module


def _doc_parameters(text: str) -> list[tuple[str, str, object]]:
    """(name, kind, default) of a written parameter list; default ... when none is written."""
    args = ast.parse(f"def _f({text}): pass").body[0].args
    out = []
    pos = args.posonlyargs + args.args
    defaults = [...] * (len(pos) - len(args.defaults)) + [ast.literal_eval(d) for d in args.defaults]
    out += [(a.arg, "positional", d) for a, d in zip(pos, defaults)]
    if args.vararg:
        out.append((args.vararg.arg, "*", ...))
    out += [(a.arg, "keyword", ... if d is None else ast.literal_eval(d)) for a, d in zip(args.kwonlyargs,
                                                                                          args.kw_defaults)]
    if args.kwarg:
        out.append((args.kwarg.arg, "**", ...))
    return out


_KIND = {inspect.Parameter.POSITIONAL_ONLY: "positional", inspect.Parameter.POSITIONAL_OR_KEYWORD: "positional",
         inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.KEYWORD_ONLY: "keyword",
         inspect.Parameter.VAR_KEYWORD: "**"}


def _code_parameters(obj, owner) -> list[tuple[str, str, object]]:
    params = list(inspect.signature(obj).parameters.values())
    if owner is not None and inspect.isfunction(obj) and not isinstance(
            inspect.getattr_static(owner, obj.__name__), staticmethod):
        params = params[1:]          # documented as Class.method(...) without self
    out = []
    for p in params:
        d = ... if p.default is inspect.Parameter.empty else p.default
        if callable(d) or repr(d) == "<factory>":
            d = "<factory>"
        out.append((p.name, _KIND[p.kind], d))
    return out


def _top_level_items(text: str) -> int:
    depth, n = 0, 1
    for ch in text:
        depth += ch in "([{"
        depth -= ch in ")]}"
        n += ch == "," and depth == 0
    return n


def _signatures():
    return [(s, mod) for s, mod in _api_spans() if SIGNATURE.match(s)]


def test_api_md_documents_signatures_at_all():
    sigs = _signatures()
    assert len(sigs) >= 30, sigs        # the page is written in the checked form


@pytest.mark.parametrize("span,module", _signatures(), ids=lambda v: v if isinstance(v, str) else "")
def test_api_md_signature_matches_the_code(span, module):
    name, params, ret = SIGNATURE.match(span).groups()
    obj, owner = _resolve(name, module)
    doc = _doc_parameters(params)
    code = _code_parameters(obj, owner)
    for (dn, dk, dd), (cn, ck, cd) in zip(doc, code):
        assert (dn, dk) == (cn, ck), f"{span}: parameter {dn!r} ({dk}) is {cn!r} ({ck}) in the code"
        if dd is not ... or cd is not ...:
            assert cd == "<factory>" or dd == cd, f"{span}: {dn} defaults to {cd!r} in the code, not {dd!r}"
    assert len(doc) == len(code), f"{span}: the code has parameters {[c[0] for c in code]}"
    if ret is None or inspect.isclass(obj):
        return
    ann = inspect.signature(obj).return_annotation
    if ann is inspect.Signature.empty:
        return               # unannotated: the doctests below exercise the documented result
    ann = (ann if isinstance(ann, str) else getattr(ann, "__name__", repr(ann))).strip("'\"").replace(" ", "")
    ret = ret.replace(" ", "")
    if ret.startswith("("):
        assert ann.startswith("tuple[") and _top_level_items(ann[6:-1]) == _top_level_items(ret[1:-1]), (
            f"{span}: documented as a {_top_level_items(ret[1:-1])}-tuple, annotated {ann}")
    else:
        assert ann == ret, f"{span}: documented to return {ret}, annotated {ann}"


def test_api_md_names_resolve():
    """Dotted heli_sitl/autopilot_bridge names, capitalised names (classes, errors, tables) and module paths
    written on the page exist."""
    modules = {heli_sitl}
    spans = list(_api_spans())
    for s, mod in spans:
        if re.fullmatch(r"(heli_sitl|autopilot_bridge)(\.\w+)+", s):
            obj, _ = _resolve(s)
            if inspect.ismodule(obj):
                modules.add(obj)
        if mod is not None:
            modules.add(mod)
    for path in MODULE_PATH.findall(API.read_text()):
        assert (REPO / path).is_file(), path
        modules.add(importlib.import_module(path[:-3].replace("/", ".")))
    for s, mod in spans:
        if re.fullmatch(r"[A-Z][A-Za-z_]*", s) and s not in ("True", "False", "None"):
            assert any(hasattr(m, s) for m in modules), f"{s}: not in {sorted(m.__name__ for m in modules)}"


def test_api_md_option_table_is_the_models():
    rows = {}
    for line in API.read_text().split("## Options", 1)[1].split("\n## ", 1)[0].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = cells[1:]
    defaults = SimOptions()
    assert set(rows) == set(SimOptions.__dataclass_fields__)
    for field, (values, default) in rows.items():
        written = [ast.literal_eval(s) for s in SPAN.findall(values) if s[0] in "\"'" or s in ("True", "False")]
        if field in CHOICES:
            assert written == list(CHOICES[field]), f"{field}: api.md lists {written}, the model {CHOICES[field]}"
        elif field == "ground":
            assert written == [True, False]
        assert ast.literal_eval(default.strip("`")) == getattr(defaults, field), field


DOC_FILES = sorted([REPO / "README.md", *(REPO / "docs").glob("*.md")])


@pytest.mark.parametrize("path", DOC_FILES, ids=lambda p: p.name)
def test_doc_examples_run(path):
    res = doctest.testfile(str(path), module_relative=False, optionflags=doctest.ELLIPSIS, verbose=False,
                           report=True)
    assert res.failed == 0, f"{path.name}: {res.failed} of {res.attempted} examples failed (see the output)"


def _modules_with_examples():
    out = []
    for pkg in (heli_sitl, autopilot_bridge):
        for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            spec = importlib.util.find_spec(m.name)
            if spec.origin and spec.origin.endswith(".py") and ">>>" in Path(spec.origin).read_text():
                out.append(m.name)
    return out


def test_some_docstrings_have_examples():
    assert "heli_sitl.resources" in _modules_with_examples()


@pytest.mark.parametrize("name", _modules_with_examples())
def test_docstring_examples_run(name):
    res = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS, report=True)
    assert res.failed == 0 and res.attempted > 0, name


def test_cli_model_choices_and_defaults_come_from_the_model():
    """Every command's --flybar, --inflow, --stand, ... offers exactly the model's choices (plus "auto" where
    the command can pick from its input) and defaults to SimOptions' default or to "take it from the file"."""
    defaults = SimOptions()
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    seen = set()
    for cmd, p in sub.choices.items():
        for a in p._actions:
            if a.dest not in CHOICES:
                continue
            seen.add(a.dest)
            assert a.choices is not None, f"{cmd} --{a.dest}: no choices"
            assert [c for c in a.choices if c != "auto"] == list(CHOICES[a.dest]), f"{cmd} --{a.dest}"
            assert a.default in (getattr(defaults, a.dest), None, "auto"), f"{cmd} --{a.dest} = {a.default!r}"
    assert {"flybar", "inflow"} <= seen


OUTSIDE = re.compile(r"MODEL_NOTES|ARCHITECTURE\.md|PROTOCOLS\.md|RERUN\.md|STYLE\.md|shared/design|shared/seeds|"
                     r"\.\./shared/|/work/")


def test_no_citation_of_documents_outside_the_repository():
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split()
    hits = []
    for f in files:
        p = REPO / f
        if p.suffix not in (".py", ".md", ".toml", ".plan", ".txt", "") or not p.is_file() or p.is_symlink():
            continue
        if p.name == "test_docs.py":
            continue
        for k, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{f}:{k}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_state_output_and_command_names_are_disjoint():
    """A name means one thing: missions.signal, StepOutput and Named resolve it without an order rule."""
    from heli_sitl.state import COMMANDS, OUT_FIELDS, STATE_FIELDS
    assert not set(STATE_FIELDS) & set(OUT_FIELDS)
    assert not set(COMMANDS) & (set(STATE_FIELDS) | set(OUT_FIELDS))
    assert len(set(STATE_FIELDS)) == len(STATE_FIELDS) and len(set(OUT_FIELDS)) == len(OUT_FIELDS)


def test_architecture_md_names_every_module_and_only_files_that_exist():
    """docs/architecture.md, the map a new reader starts from, is the tree as it is: every file path it gives
    exists, and every module and subpackage of both packages appears in it (by path, or by name in the folder
    layout)."""
    text = ARCHITECTURE.read_text()
    for path in MODULE_PATH.findall(text):
        assert (REPO / path).exists(), f"docs/architecture.md names {path}, which is not in the tree"
    missing = []
    for pkg in ("heli_sitl", "autopilot_bridge"):
        for f in sorted((REPO / pkg).iterdir()):
            if f.name.startswith(("_", ".")):
                continue
            if f.suffix == ".py":
                name = f.name
            elif f.is_dir() and (f / "__init__.py").exists():
                name = f.name + "/"
            else:
                continue
            if not re.search(rf"(?<![\w.]){re.escape(name)}", text):
                missing.append(f"{pkg}/{name}")
    assert not missing, f"docs/architecture.md does not show {', '.join(missing)}"
