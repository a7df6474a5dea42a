"""The benchmarks' shared helpers (``benchmarks/_common.py``) and their report writers: each committed report
is what its script writes from its committed JSON (the same text and the same table cells; the writer pads
the columns), so a change to a writer or to the table helper that changes a report fails here."""

import ast
import importlib.util
import json
import math
import re
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
RESULTS = BENCH / "results"


def _script(name: str):
    if str(BENCH) not in sys.path:
        sys.path.append(str(BENCH))  # the scripts import _common; appended, so benchmarks/mujoco.py never shadows mujoco
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _cells(text: str) -> list:
    """The report as its lines, a table row as its stripped cells and a separator row as its width."""
    out = []
    for line in text.split("\n"):
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            out.append(("sep", len(cells)) if all(re.fullmatch(r":?-+:?", c) for c in cells) else ("row", cells))
        else:
            out.append(("text", line))
    return out


def test_the_table_helper_writes_a_markdown_table_of_the_cells_as_given():
    common = _script("_common")
    table = common.md_table(["name", "cost"], [["a", "1.50"], ["bbb", 2]])
    assert table.split("\n") == ["| name   | cost   |", "|--------|--------|", "| a      | 1.50   |",
                                 "| bbb    | 2      |"]  # no number parsing: "1.50" stays as written
    assert _cells(table) == [("row", ["name", "cost"]), ("sep", 2), ("row", ["a", "1.50"]), ("row", ["bbb", "2"])]
    assert common.fmt(None) == "—" and common.fmt(2.0 / 3) == "0.6667" and common.fmt(1.0, "{:.2f}") == "1.00"
    assert common.json_float(math.inf) is None and common.json_float(math.nan) is None
    assert common.json_float(None) is None and common.json_float(2) == 2.0


def test_json_files_end_with_a_newline_and_compact_ones_have_no_spaces(tmp_path):
    common = _script("_common")
    common.write_json(tmp_path / "a.json", {"x": [1, 2]})
    common.write_json(tmp_path / "b.json", {"x": [1, 2]}, compact=True)
    assert (tmp_path / "a.json").read_text() == '{\n "x": [\n  1,\n  2\n ]\n}\n'
    assert (tmp_path / "b.json").read_text() == '{"x":[1,2]}\n'
    commit = common.git_commit(short=True)
    assert commit is None or re.fullmatch(r"[0-9a-f]{7,40}", commit)


REPORTS = [("ddp_throughput", "report", "ddp_throughput"), ("unseen_crafts", "report", "unseen_crafts"),
           ("unseen_crafts", "report", "unseen_crafts_wide"), ("third_party", "markdown", "third_party"),
           ("third_party", "markdown", "third_party_settle_wind_crash_test_seeds0-259"),
           ("learning_efficiency", "markdown", "learning_efficiency"), ("run_folder", "report", "run_folder"),
           ("first_run", "report", "first_run")]


@pytest.mark.parametrize("script, writer, stem", REPORTS, ids=[r[2] for r in REPORTS])
def test_a_committed_report_is_what_its_writer_makes_of_its_json(script, writer, stem):
    if script == "third_party":
        pytest.importorskip("gymnasium")
    module = _script(script)
    data = json.loads((RESULTS / f"{stem}.json").read_text())
    assert _cells(getattr(module, writer)(data)) == _cells((RESULTS / f"{stem}.md").read_text())


def test_the_first_run_charges_a_program_to_the_package_function_that_asked_for_it():
    from types import SimpleNamespace as Frame

    site = _script("first_run")._site
    stack = [Frame(filename="/x/jaxrl_approx/learning/_learn.py", name="learn"),
             Frame(filename="/x/jaxrl_approx/ddp/_solve.py", name="solve"),
             Frame(filename="/x/jaxrl_approx/core/_lockstep.py", name="call"),  # jit wrappers: their caller's
             Frame(filename="/x/jaxrl_approx/ddp/_jit.py", name="call"),
             Frame(filename="/venv/jax/_src/pjit.py", name="cache_miss")]
    assert site(stack) == "ddp/_solve.py:solve"
    assert site(stack[-1:]) == "(outside the package)"


def test_no_script_uses_another_scripts_private_names():
    scripts = {p.stem for p in BENCH.glob("*.py")}
    found = []
    for path in sorted(BENCH.glob("*.py")):
        tree = ast.parse(path.read_text())
        aliases = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                   for a in node.names if a.name in scripts}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module in scripts:
                found += [f"{path.name}:{node.lineno} {node.module}.{a.name}" for a in node.names
                          if a.name.startswith("_")]
            elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                  and node.attr.startswith("_") and not node.attr.startswith("__")):
                found.append(f"{path.name}:{node.lineno} {node.value.id}.{node.attr}")
    assert not found, f"a script's private helper used by another (move it to benchmarks/_common.py): {found}"
