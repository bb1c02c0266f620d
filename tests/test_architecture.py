"""The package's shape: no import circle (module-level or deferred imports inside functions), the
subpackages importing only along the allowed-dependency table (also in ``docs/modules.md``), no
module over 500 lines without its reason stated at its top, and the module map in
``docs/modules.md`` matching the tree."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "epcontrol"
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, known) -> set[str]:
    """Modules of the package that ``name`` imports anywhere in its source (a parent package
    that is only passed through, e.g. ``from .. import laws``, does not count)."""
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        out.update(t for t in targets if t in known and t != name and not name.startswith(t + "."))
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_circle_and_only_circles():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


def test_no_import_circle_in_the_package():
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert _cycles(graph) == []


#: the top-level modules by group; a subpackage is its own group, ``epcontrol/__init__.py`` is "package"
TOP_LEVEL = {
    "base": ("_signals", "checks", "commands", "data", "data_files", "errors", "jit", "laws", "plotting",
             "progress", "results", "roots", "schema", "script_files", "toml_io"),
    "analysis": ("analysis",),
    "config": ("config",),
    "data_sets": ("data_derive", "data_derive_badin", "data_fetch"),
    "cli": ("cli", "run_times"),
}

#: group -> the other groups its modules may import (anywhere, function-local imports included)
ALLOWED = {
    "base": set(),
    "muscles": {"base"},
    "fem": {"base", "muscles"},
    "models": {"base", "fem", "muscles"},
    "analysis": {"base", "fem", "muscles"},
    "controllers": {"base", "analysis"},
    "envs": {"base", "fem", "muscles", "models", "controllers"},
    "protocols": {"base", "fem", "muscles", "models", "analysis", "controllers"},
    "config": {"base", "protocols"},
    "sweeps": {"base", "config", "protocols"},
    "data_sets": {"base", "fem", "models"},
    "cli": {"base", "fem", "muscles", "models", "analysis", "controllers", "envs", "protocols", "config",
            "sweeps", "data_sets"},
    "package": {"base", "envs"},
}

#: single module imports outside the table, each with its reason (delete the entry with the import)
KNOWN_EXCEPTIONS: set = set()

#: what the table must keep, whatever else changes in it
FORBIDDEN = {
    "fem": {"models", "envs", "protocols", "cli", "sweeps", "controllers", "analysis"},
    "models": {"envs", "protocols", "cli", "sweeps", "controllers"},
    "envs": {"protocols", "sweeps", "cli"},
    "controllers": {"envs", "protocols", "sweeps", "cli"},
    "muscles": {"fem", "models", "envs", "protocols", "cli"},
    "base": set(ALLOWED) - {"base"},
}


def _group(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "package"
    if (PKG / parts[1]).is_dir():
        return parts[1]
    for group, names in TOP_LEVEL.items():
        if parts[1] in names:
            return group
    raise AssertionError(f"top-level module {module} is in no group of TOP_LEVEL: add it (and to docs/modules.md)")


def _forbidden_edges(graph: dict[str, set[str]], group, allowed, exceptions) -> list[str]:
    """``a -> b`` for every import of ``graph`` whose groups the ``allowed`` table does not permit."""
    return sorted(f"{a} -> {b} ({group(a)} -> {group(b)})" for a, targets in graph.items() for b in targets
                  if group(a) != group(b) and group(b) not in allowed[group(a)] and (a, b) not in exceptions)


def test_the_dependency_checker_finds_a_forbidden_edge_and_only_those():
    graph = {"p.fem.a": {"p.models.b", "p.errors"}, "p.models.b": {"p.fem.a"}, "p.errors": set()}
    group = {"p.fem.a": "fem", "p.models.b": "models", "p.errors": "base"}.get
    allowed = {"fem": {"base"}, "models": {"fem", "base"}, "base": set()}
    assert _forbidden_edges(graph, group, allowed, set()) == ["p.fem.a -> p.models.b (fem -> models)"]
    assert _forbidden_edges(graph, group, allowed, {("p.fem.a", "p.models.b")}) == []


def test_the_dependency_table_is_layered_and_keeps_its_rules():
    assert set(ALLOWED) == set(TOP_LEVEL) | {d.name for d in PKG.iterdir() if (d / "__init__.py").is_file()} | {"package"}
    assert _cycles({g: set(a) for g, a in ALLOWED.items()}) == []
    assert {g: sorted(ALLOWED[g] & bad) for g, bad in FORBIDDEN.items()} == {g: [] for g in FORBIDDEN}


def test_subpackages_import_only_along_the_dependency_table():
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert _forbidden_edges(graph, _group, ALLOWED, KNOWN_EXCEPTIONS) == []


def test_the_dependency_table_in_the_docs_is_this_one():
    text = (ROOT / "docs" / "modules.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| \*\*(\w+)\*\* \| ([^|]*) \| ([^|]*) \|$", text, re.M)
    docs = {g: {w.strip("` ") for w in may.split(",") if w.strip("` —")} for g, _, may in rows}
    assert docs == ALLOWED
    members = {g: {w.strip("` ").removeprefix("epcontrol/").removesuffix(".py") for w in mem.split(",")}
               for g, mem, _ in rows if g in TOP_LEVEL}
    assert members == {g: set(names) for g, names in TOP_LEVEL.items()}


def test_long_modules_say_why_at_their_top():
    long = []
    for name, p in _modules().items():
        text = p.read_text(encoding="utf-8")
        if text.count("\n") <= MAX_LINES:
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        if not re.search(r"^Size: \S", doc, re.M):
            long.append(f"{name} ({text.count(chr(10))} lines)")
    assert long == [], "modules over 500 lines without a 'Size: <reason>' line in their docstring"


def test_the_module_map_matches_the_tree():
    text = (ROOT / "docs" / "modules.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\| `(epcontrol/[\w/]+\.py)` \|", text, re.M))
    tree = {p.relative_to(ROOT).as_posix() for p in PKG.rglob("*.py")}
    assert sorted(tree - listed) == [], "modules missing from docs/modules.md"
    assert sorted(listed - tree) == [], "docs/modules.md lists modules that do not exist"


def test_the_test_folders_are_the_subpackages():
    """The tests are arranged by subpackage (docs/modules.md, "Tests"): each folder of tests/ is
    named after one."""
    subpackages = {d.name for d in PKG.iterdir() if (d / "__init__.py").is_file()}
    folders = {d.name for d in (ROOT / "tests").iterdir() if d.is_dir() and not d.name.startswith(("_", "."))}
    assert sorted(folders - subpackages) == []
