"""The notebooks: each source ``notebooks/NN_name.py`` (jupytext percent) has its executed
``NN_name.ipynb`` beside it, with the same code, outputs, no errors and under 1 MB (fast,
plain JSON); every notebook executes in a Jupyter kernel without error in its quick mode
(slow tier, ``make test-all``, which installs the ``[notebooks]`` extra)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "notebooks"))
import build  # noqa: E402

SOURCES = build.sources()


def percent_cells(text: str) -> list[tuple[str, str]]:
    """(cell type, stripped source) of a jupytext percent script, its YAML header skipped."""
    lines = text.splitlines()
    if lines and lines[0] == "# ---":
        lines = lines[lines.index("# ---", 1) + 1 :]
    cells, kind, body = [], None, []
    for line in [*lines, "# %% end"]:
        if line.startswith("# %%"):
            if kind is not None:
                cells.append((kind, "\n".join(body).strip()))
            kind, body = ("markdown" if "[markdown]" in line else "code"), []
        else:
            body.append(line)
    return cells


def test_there_are_five_notebooks():
    assert [p.stem[:2] for p in SOURCES] == ["01", "02", "03", "04", "05"]


@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.stem)
def test_notebook_is_executed_and_in_sync_with_its_source(source):
    path = source.with_suffix(".ipynb")
    assert path.is_file(), f"{path.name} missing: run make notebooks"
    assert path.stat().st_size < build.MAX_BYTES
    notebook = json.loads(path.read_text())
    code = [c for c in notebook["cells"] if c["cell_type"] == "code"]
    expected = [body for kind, body in percent_cells(source.read_text()) if kind == "code"]
    assert ["".join(c["source"]).strip() for c in code] == expected, (
        f"{path.name} is older than {source.name}: run make notebooks"
    )
    outputs = [o for c in code for o in c["outputs"]]
    assert not [o for o in outputs if o["output_type"] == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure"
    assert all(c["execution_count"] is not None for c in code), "not executed"


def test_percent_cells_matches_jupytext_where_installed(tmp_path):
    jupytext = pytest.importorskip("jupytext")
    source = tmp_path / "00_x.py"
    source.write_text(
        "# ---\n# jupyter:\n#   jupytext:\n#     formats: ipynb,py:percent\n# ---\n\n"
        "# %% [markdown]\n# # Title\n#\n# text\n\n# %%\nimport math\n\nx = 1\n\n\n"
        "# %%\nprint(math.pi * x)\n"
    )
    notebook = jupytext.read(source)
    ours = percent_cells(source.read_text())
    assert [c.cell_type for c in notebook.cells] == [kind for kind, _ in ours]
    theirs = [c.source.strip() for c in notebook.cells if c.cell_type == "code"]
    assert theirs == [body for kind, body in ours if kind == "code"]


@pytest.mark.slow
@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.stem)
def test_notebook_executes(source, tmp_path):
    pytest.importorskip("nbclient", reason="make test-all installs the [notebooks] extra")
    build.execute(source, quick=True, figures=tmp_path, timeout=600)
