"""The package's shape: rooms import only rooms below them, no module imports itself through others,
tests and benchmarks use public names, functions stay short enough to read (numeric kernels excepted,
by name), docstrings hold no commit hashes and the top level exports a bounded number of names."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "jaxrl_approx"

# What each room may import (besides itself). Data flows core -> ddp, systems -> learning -> craft
# -> pilots -> report -> cli; ddp and systems are side by side and do not import each other, and so are
# craft and envs (ready-made models and problems, optional extras such as MuJoCo's).
ALLOWED = {
    "core": set(),
    "ddp": {"core"},
    "systems": {"core"},
    "learning": {"core", "ddp", "systems"},
    "envs": {"core", "ddp", "systems", "learning"},
    "craft": {"core", "ddp", "systems", "learning"},
    "pilots": {"core", "ddp", "systems", "learning", "craft", "envs"},
    "report": {"core", "ddp", "systems", "learning", "craft", "pilots", "envs"},
    "cli": {"core", "ddp", "systems", "learning", "craft", "pilots", "report", "envs"},
    "__main__": {"cli"},
}

# Numeric kernels written as one traced program, where splitting would only move lines around.
LONG_KERNELS = {"backward_pass", "step", "_line_search", "boxqp"}
MAX_BODY_LINES = 60


def _room(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "jaxrl_approx" or len(parts) < 2:
        return None
    return parts[1]


def _imports(path: Path):
    """Absolute names of the jaxrl_approx modules that ``path`` imports (anywhere in the file)."""
    rel = path.relative_to(ROOT).with_suffix("")
    module = ".".join(rel.parts)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    package = package.removesuffix(".__init__")
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if node.module:
                yield node.lineno, target
            else:  # "from .. import ddp" imports the module jaxrl_approx.ddp
                for alias in node.names:
                    yield node.lineno, f"{target}.{alias.name}"


def _package_files():
    return sorted(p for p in PKG.rglob("*.py"))


def test_every_module_lives_in_a_room():
    top = {p.name for p in PKG.glob("*.py")}
    assert {"__init__.py", "cli.py"} <= top <= {"__init__.py", "__main__.py", "cli.py"}
    rooms = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert rooms == set(ALLOWED) - {"cli", "__main__"}


@pytest.mark.parametrize("path", _package_files(), ids=lambda p: str(p.relative_to(PKG)))
def test_rooms_import_only_rooms_below(path):
    rel = path.relative_to(PKG)
    if rel.parts == ("__init__.py",):
        return  # the top level re-exports everything
    own = rel.parts[0].removesuffix(".py")
    wrong = []
    for line, target in _imports(path):
        room = _room(target)
        if room is None or room == own or target == "jaxrl_approx":
            if target == "jaxrl_approx" and own != "cli":
                wrong.append((line, target))
            continue
        room = room.removesuffix(".py")
        if room not in ALLOWED[own]:
            wrong.append((line, target))
    assert not wrong, f"{rel} imports rooms above it or beside it: {wrong}"


# The core's plumbing is not exported (``jaxrl_approx.core`` holds what users need); its own tests import it
# from where it lives.
PLUMBING = {"jaxrl_approx.core._files", "jaxrl_approx.core._lockstep", "jaxrl_approx.core._resources"}


def _public_only(path: Path):
    bad = []
    for line, target in _imports(path):
        if target in PLUMBING:
            continue
        if target.startswith("jaxrl_approx") and any(p.startswith("_") for p in target.split(".")[1:]):
            bad.append((line, target))
    for node in ast.walk(ast.parse(path.read_text(), str(path))):  # from jaxrl_approx.x import _private
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("jaxrl_approx"):
            bad += [(node.lineno, f"{node.module}.{a.name}") for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")]
    return bad


@pytest.mark.parametrize("folder", ["tests", "benchmarks"])
def test_tests_and_benchmarks_import_public_names_only(folder):
    bad = {str(p.relative_to(ROOT)): _public_only(p) for p in sorted((ROOT / folder).rglob("*.py"))}
    assert not {k: v for k, v in bad.items() if v}


def test_functions_are_short():
    long = []
    for path in _package_files():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name not in LONG_KERNELS:
                first = node.body[0]
                if isinstance(first, ast.Expr) and isinstance(getattr(first, "value", None), ast.Constant):
                    start = node.body[1].lineno if len(node.body) > 1 else node.end_lineno
                else:
                    start = first.lineno
                n = node.end_lineno - start + 1
                if n > MAX_BODY_LINES:
                    long.append(f"{path.relative_to(PKG)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long


def test_the_import_check_sees_a_violation(tmp_path):
    # The checker itself: a relative import of a room above is resolved and caught.
    fake = ROOT / "jaxrl_approx" / "core" / "_probe_for_test.py"
    lines = list(_imports_text("from ..pilots import compare_pilots\nfrom . import _rollout\n", fake))
    assert ("jaxrl_approx.pilots" in [t for _, t in lines]) and ("jaxrl_approx.core._rollout" in [t for _, t in lines])


def _imports_text(text: str, path: Path):
    tmp = path.with_name("_probe_tmp.py")
    try:
        tmp.write_text(text)
        yield from list(_imports(tmp))
    finally:
        tmp.unlink()


# --------------------------------------------------------------------------- import circles
def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports, relative or absolute, at the top or inside a function
    (an import moved into a function hides a circle, it does not remove it). ``from .x import y`` is an
    edge to ``.x``; ``from . import y`` to the module ``y`` if there is one, else to the package."""
    modules = {_module_name(p): p for p in _package_files()}

    def resolve(target: str) -> str | None:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        return target or None

    graph = {}
    for name, path in modules.items():
        targets = {resolve(t) for _, t in _imports(path) if t.startswith("jaxrl_approx")}
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_no_import_circles():
    circles = _cycles(_import_graph())
    assert not circles, f"modules that import each other (move the shared piece into a module both import): {circles}"


def test_the_circle_check_sees_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    # and the graph is built from relative imports: the ddp solve imports its feasibility phase
    assert "jaxrl_approx.ddp._feasibility" in _import_graph()["jaxrl_approx.ddp._solve"]


# --------------------------------------------------------------------------- commit hashes in docstrings
# A commit hash: 7-40 hex digits in backticks (not a decimal number: at least one letter), or a bare word of
# 7-40 lowercase hex digits with at least one letter and one digit (not a 0x constant, not part of a longer
# word or identifier).
_TICKED_HEX = re.compile(r"`([0-9a-fA-F]{7,40})`")
_BARE_HEX = re.compile(r"(?<![0-9A-Za-z_.#])(?<!0x)([0-9a-f]{7,40})(?![0-9A-Za-z_])")


def _commit_hashes(text: str) -> list[str]:
    ticked = [t for t in _TICKED_HEX.findall(text) if re.search("[a-fA-F]", t)]
    bare = [t for t in _BARE_HEX.findall(text) if re.search("[a-f]", t) and re.search("[0-9]", t)]
    return sorted(set(ticked) | set(bare))


def _docstrings(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield getattr(node, "name", "<module>"), doc


def test_docstrings_hold_no_commit_hashes():
    found = [f"{path.relative_to(PKG)} {name}: {hashes}" for path in _package_files()
             for name, doc in _docstrings(path) if (hashes := _commit_hashes(doc))]
    assert not found, f"measurement history belongs in benchmarks/README.md, not in docstrings: {found}"


def test_the_hash_check_sees_a_hash_and_spares_constants():
    assert _commit_hashes("with drag identified (`4a0e5c3`) 37 of 38 points") == ["4a0e5c3"]
    assert _commit_hashes("measured at 1dfc8f8, then at `DEADBEEF`") == ["1dfc8f8", "DEADBEEF"]
    assert _commit_hashes("a 40-digit one 5df6e04d1c1c2a9b8e7f6a5b4c3d2e1f00112233 too") == [
        "5df6e04d1c1c2a9b8e7f6a5b4c3d2e1f00112233"]
    for clean in ("mask 0xdeadbeef1", "1234567 trials", "the word deadbeefcafe", "mu_max=1e10 and 1e-12",
                  "sha256 " + "ab12" * 16, "an_id_ab12cd3 or ab12cd3_x", "`1234`", "a cap of ``1000000`` trials"):
        assert _commit_hashes(clean) == [], clean


# --------------------------------------------------------------------------- the top level's size
# The names the top level exports, rooms and the lazily loaded rooms included (docs/jobs.md: the jobs and the
# types they take and return); a name that moved off resolves with a DeprecationWarning (tests/test_api.py).
MAX_TOP_LEVEL_NAMES = 40
# What jaxrl_approx.core exports: what users need (no files, checksums, locks, signal guards, batching).
MAX_CORE_NAMES = 16
PLUMBING_MODULES = {"_files", "_lockstep", "_dtype", "_deprecation"}


def _exported(init: Path) -> dict[str, str]:
    """``{name: module it comes from}`` for the names an ``__init__.py`` re-exports (``from x import name as
    name``, ``__all__``, and the lazily loaded rooms of a ``_LAZY`` tuple)."""
    names = {}
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.ImportFrom):
            names |= {a.asname: node.module or a.name for a in node.names if a.asname and a.asname == a.name}
        elif isinstance(node, ast.Assign) and any(getattr(t, "id", None) in ("__all__", "_LAZY")
                                                  for t in node.targets):
            names |= {n: n for n in ast.literal_eval(node.value)}
    return {n: m for n, m in names.items() if not n.startswith("_")}


def _top_level_names() -> list[str]:
    return sorted(_exported(PKG / "__init__.py"))


def test_the_top_level_exports_a_bounded_number_of_names():
    import jaxrl_approx

    names = _top_level_names()
    assert all(hasattr(jaxrl_approx, n) for n in names)
    assert len(names) <= MAX_TOP_LEVEL_NAMES, f"{len(names)} top-level names (at most {MAX_TOP_LEVEL_NAMES})"
    public = {n for n in dir(jaxrl_approx) if not n.startswith("_")} - {"cli", "__main__"}  # imported by tests
    assert public <= set(names) | {p.name for p in PKG.iterdir() if (p / "__init__.py").exists()}, public


def test_core_exports_only_what_users_need():
    exported = _exported(PKG / "core" / "__init__.py")
    assert len(exported) <= MAX_CORE_NAMES, sorted(exported)
    plumbing = {n: m for n, m in exported.items() if m in PLUMBING_MODULES}
    assert not plumbing, f"jaxrl_approx.core exports plumbing: {plumbing}"
    assert {"ControlProblem", "Policy", "Trajectory", "rollout", "simulate"} <= set(exported)
