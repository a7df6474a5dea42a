"""Packaging: one version, the licence, typed, the dependencies it declares are the ones it imports."""

import ast
import importlib.metadata
import tomllib
from pathlib import Path

import jaxrl_approx

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_one_version_source():
    project = PYPROJECT["project"]
    assert "version" not in project and project["dynamic"] == ["version"]
    assert PYPROJECT["tool"]["hatch"]["version"]["path"] == "jaxrl_approx/__init__.py"
    assert importlib.metadata.version("jaxrl_approx") == jaxrl_approx.__version__


def test_the_mit_licence_is_declared_and_shipped():
    assert PYPROJECT["project"]["license"] == "MIT"  # an SPDX expression
    assert "LICENSE" in PYPROJECT["project"]["license-files"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "WITHOUT WARRANTY OF ANY KIND" in text


def test_the_package_is_typed_and_runs_as_a_module():
    assert (ROOT / "jaxrl_approx" / "py.typed").is_file()
    assert (ROOT / "jaxrl_approx" / "__main__.py").is_file()
    assert PYPROJECT["project"]["scripts"]["jaxrl-approx"] == "jaxrl_approx.cli:main"


def _imported_top_level_modules():
    names = set()
    for path in (ROOT / "jaxrl_approx").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


def test_every_declared_dependency_is_imported_with_a_floor():
    imported = _imported_top_level_modules()
    for requirement in PYPROJECT["project"]["dependencies"]:
        name = requirement.split(">=")[0].strip()
        assert ">=" in requirement, f"{requirement}: no floor"
        module = {"jaxlib": "jax"}.get(name, name)  # jaxlib is jax's backend, imported through it
        assert module in imported, f"{name} is declared but never imported"


def test_ruff_is_configured():
    ruff = PYPROJECT["tool"]["ruff"]
    assert ruff["line-length"] == 120 and {"E", "F", "I"} <= set(ruff["lint"]["select"])


def test_the_docs_extra_is_in_the_test_extra():
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert "jaxrl_approx[docs]" in extras["test"]
    assert {r.split(">=")[0] for r in extras["docs"]} >= {"mkdocs", "mkdocstrings-python", "mkdocs-jupyter"}


def test_the_dask_extra_is_in_the_test_extra():  # tests/test_sweep.py starts a real LocalCluster
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert "jaxrl_approx[dask]" in extras["test"] and extras["dask"][0].startswith("dask[distributed]>=")


def test_the_ray_extra_is_in_the_test_extra():  # tests/test_sweep.py starts a real local Ray instance
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert "jaxrl_approx[ray]" in extras["test"] and extras["ray"][0].startswith("ray>=")


def test_the_package_is_ruff_clean():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-m", "ruff", "check", "jaxrl_approx"], cwd=root, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
