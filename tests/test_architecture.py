"""The package's shape: rooms import only rooms below them, tests and benchmarks use public names,
and functions stay short enough to read (numeric kernels excepted, by name)."""

import ast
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
    "craft": {"core", "ddp", "systems", "learning"},
    "envs": {"core", "ddp", "systems", "learning"},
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


def _public_only(path: Path):
    bad = []
    for line, target in _imports(path):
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
