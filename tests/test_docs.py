"""The documentation site builds with strict warnings (mkdocs, mkdocstrings, mkdocs-jupyter), with the
notebook shown with its outputs and every room's public names documented; every code block of README.md and
docs/*.md runs (the blocks of a file in order, in one namespace), or says above it why it cannot:
``<!-- docs-test: skip (the reason) -->``."""

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NEEDED = ("mkdocs", "mkdocstrings", "mkdocstrings_handlers.python", "mkdocs_jupyter")
MISSING = [m for m in NEEDED if importlib.util.find_spec(m.split(".")[0]) is None
           or (m == "mkdocstrings_handlers.python" and importlib.util.find_spec("mkdocstrings_handlers") is None)]


def test_the_notebook_is_committed_with_its_outputs():
    nb = nbformat.read(ROOT / "notebooks" / "quickstart.ipynb", as_version=4)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    text = "".join(o.get("text", "") for o in outputs)
    assert "learned / oracle =" in text, "run the notebook and save it with its outputs"
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 3
    assert not [o for o in outputs if o.get("output_type") == "error"]


@pytest.mark.skipif(bool(MISSING), reason=f"the docs extra is not installed (missing {', '.join(MISSING)}); "
                    "python -m pip install -e '.[docs]'")
def test_the_site_builds_strictly(tmp_path):
    site = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
                           "-d", str(site)], cwd=tmp_path, capture_output=True, text=True)  # caches go to tmp_path
    assert done.returncode == 0, done.stdout + done.stderr
    notebook = (site / "quickstart" / "index.html").read_text()
    assert "learned / oracle =" in notebook and "data:image/png;base64" in notebook  # shown with its outputs
    pilots = (site / "api" / "pilots" / "index.html").read_text()
    for name in ("compare_pilots", "KeyboardPilot", "PilotResult", "LearnedPilot"):
        assert f'id="jaxrl_approx.pilots.{name}"' in pilots, name
    assert 'id="jaxrl_approx.learning.learn"' in (site / "api" / "learning" / "index.html").read_text()
    assert "Examples" in (site / "api" / "learning" / "index.html").read_text()
    # the docstrings' cross-references render as links (400 on the API pages when they were converted, 132 before,
    # those of the signatures), and no Sphinx role is left as raw text
    api = {p.parent.name: p.read_text() for p in (site / "api").glob("*/index.html")}
    assert sum(page.count('class="autorefs autorefs-internal"') for page in api.values()) >= 350
    assert not [name for name, page in api.items() if SPHINX_ROLE.search(page)]
    assert 'href="../systems/#jaxrl_approx.systems.TrialRecorder"><code>TrialRecorder</code></a>' in api["learning"]


# A role as Sphinx writes it (:func:`~jaxrl_approx.learn`); mkdocstrings shows it as raw text.
SPHINX_ROLE = re.compile(r":(?:py:)?(?:func|class|attr|meth|mod|data|exc|obj|const):`")


def test_no_docstring_holds_a_sphinx_role():
    found = [f"{path.relative_to(ROOT)}:{n}" for path in sorted((ROOT / "jaxrl_approx").rglob("*.py"))
             for n, line in enumerate(path.read_text().split("\n"), 1) if SPHINX_ROLE.search(line)]
    assert not found, ("a Sphinx role renders as raw text in the API reference; write a cross-reference, "
                       f"[`Name`][jaxrl_approx.room.Name], or plain code, ``name``: {found}")


def _mini_site(tmp_path, reference: str):
    """A one-page site with this project's mkdocstrings options, documenting a module whose docstring holds
    ``reference``; returns the strict build's outcome."""
    import yaml

    ours = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    mkdocstrings = next(p["mkdocstrings"] for p in ours["plugins"] if isinstance(p, dict) and "mkdocstrings" in p)
    mkdocstrings["handlers"]["python"]["paths"] = [str(tmp_path)]
    (tmp_path / "docs").mkdir(parents=True)
    (tmp_path / "docs" / "index.md").write_text("# mini\n\n::: minimod\n")
    (tmp_path / "minimod.py").write_text(f'"""The module; see {reference}."""\n\n\ndef there():\n    """Here."""\n')
    config = {"site_name": "mini", "docs_dir": "docs", "plugins": [{"mkdocstrings": mkdocstrings}]}
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(config))
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
                          cwd=tmp_path, capture_output=True, text=True)


@pytest.mark.skipif(bool(MISSING), reason=f"the docs extra is not installed (missing {', '.join(MISSING)}); "
                    "python -m pip install -e '.[docs]'")
def test_an_unresolved_cross_reference_fails_the_strict_build(tmp_path):
    good = _mini_site(tmp_path / "good", "[`there`][minimod.there]")
    assert good.returncode == 0, good.stdout + good.stderr
    assert 'href="#minimod.there"' in (tmp_path / "good" / "site" / "index.html").read_text()
    bad = _mini_site(tmp_path / "bad", "[`nowhere`][minimod.nowhere]")
    assert bad.returncode != 0
    assert "Could not find cross-reference target 'minimod.nowhere'" in bad.stdout + bad.stderr


# --------------------------------------------------------------------------- the code blocks run
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKIP = re.compile(r"^<!-- docs-test: skip \((?P<reason>[^)]*\S[^)]*)\) -->$")
FENCE = re.compile(r"^```(?P<lang>\S*)\s*$")
# These pages learn on the craft (budgets 30 and 60) or many problems at once: minutes, so they run with -m slow.
SLOW = {"README.md", "learning.md", "noise.md", "many.md"}


class Block(NamedTuple):
    line: int  # of the opening fence, 1-based
    lang: str
    code: str
    skip: str | None  # the stated reason, for a block marked to skip


def _blocks(path: Path) -> list[Block]:
    lines, blocks, i = path.read_text().split("\n"), [], 0
    while i < len(lines):
        fence = FENCE.match(lines[i])
        if not fence:
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
        marker = SKIP.match(lines[i - 1]) if i else None
        blocks.append(Block(i + 1, fence["lang"], "\n".join(lines[i + 1:end]), marker["reason"] if marker else None))
        i = end + 1
    return blocks


def test_every_code_block_runs_or_says_why_not():
    wrong = [f"{p.relative_to(ROOT)}:{b.line} ({b.lang or 'no language'})" for p in DOC_FILES for b in _blocks(p)
             if b.skip is None and b.lang != "python"]
    assert not wrong, ("a block that is not Python must say why it does not run, on the line above it: "
                       f"<!-- docs-test: skip (the reason) -->: {wrong}")
    assert {p.name for p in RUNNABLE} >= {"README.md", "gymnasium.md"}
    assert sum(len(_runnable(p)) for p in RUNNABLE) >= 8


def test_the_block_reader_sees_blocks_and_reasons(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("text\n<!-- docs-test: skip (needs a robot) -->\n```bash\nfly\n```\n\n```python\nx = 1\n"
                    "y = x\n```\n<!-- docs-test: skip () -->\n```python\nz\n```\n")
    assert _blocks(page) == [Block(3, "bash", "fly", "needs a robot"), Block(7, "python", "x = 1\ny = x", None),
                             Block(12, "python", "z", None)]  # an empty reason is no reason


# An older call form in a code block is an error, as in the suite (pyproject.toml's filterwarnings).
_RUNNER = """
import json, sys, warnings
warnings.filterwarnings("error", message=r".* is deprecated; use .* \\(see docs/jobs\\.md\\)\\.",
                        category=DeprecationWarning)
blocks = json.loads(sys.argv[1])
namespace = {"__name__": "__main__"}
for name, code in blocks:
    exec(compile(code, name, "exec"), namespace)
"""


def _runnable(path: Path) -> list[tuple[str, str]]:
    return [(f"{path.relative_to(ROOT)}:{b.line}", b.code) for b in _blocks(path)
            if b.lang == "python" and b.skip is None]


RUNNABLE = [p for p in DOC_FILES if _runnable(p)]


def _run_blocks(path: Path, tmp_path):
    blocks = _runnable(path)
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", _RUNNER, json.dumps(blocks)], cwd=tmp_path, capture_output=True,
                          text=True, env=env, timeout=3600)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-8000:]


@pytest.mark.parametrize("path", [p for p in RUNNABLE if p.name not in SLOW], ids=lambda p: p.name)
def test_the_code_blocks_run(path, tmp_path):
    _run_blocks(path, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in RUNNABLE if p.name in SLOW], ids=lambda p: p.name)
def test_the_code_blocks_run_slow(path, tmp_path):
    _run_blocks(path, tmp_path)
