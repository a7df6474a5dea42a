"""The documentation site builds with strict warnings (mkdocs, mkdocstrings, mkdocs-jupyter), with the
notebook shown with its outputs and every room's public names documented."""

import importlib.util
import subprocess
import sys
from pathlib import Path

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
