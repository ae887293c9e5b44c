"""The notebooks run top to bottom, unedited, on a real run and a real ablation (nbclient)."""

from __future__ import annotations

import json

import nbformat
import pytest
from nbclient import NotebookClient
from support import TESTS

NOTEBOOKS = TESTS.parent / "notebooks"


def execute(name: str) -> nbformat.NotebookNode:
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = NotebookClient(notebook, timeout=240, kernel_name="python3", resources={"metadata": {"path": NOTEBOOKS}})
    client.execute()  # raises CellExecutionError on the first failing cell
    return notebook


def outputs(notebook: nbformat.NotebookNode, mime: str) -> list[str]:
    return [
        output["data"][mime]
        for cell in notebook.cells
        if cell.cell_type == "code"
        for output in cell.outputs
        if mime in output.get("data", {})
    ]


@pytest.mark.parametrize("name", ["population.ipynb", "ablation.ipynb"])
def test_notebooks_are_kept_without_outputs_and_take_a_parameters_cell(name):
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(notebook)
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert all(cell.outputs == [] and cell.execution_count is None for cell in code)
    tagged = [cell for cell in code if "parameters" in cell.metadata.get("tags", [])]
    assert len(tagged) == 1 and tagged[0] is code[0]


def test_population_notebook_runs_on_a_real_run(small_run, monkeypatch):
    monkeypatch.setenv("EVO_AOR_RUN", str(small_run.path))
    notebook = execute("population.ipynb")
    assert len(outputs(notebook, "image/png")) >= 7  # every plot was drawn as an image
    text = "\n".join(outputs(notebook, "text/plain"))
    assert str(small_run.path) in text  # the parameter chose this run
    assert "a tune run makes no LLM calls" in text
    assert f"{small_run.summary.best_program} (" in text  # the summary names the engine's best


def test_ablation_notebook_runs_on_a_real_ablation(tiny_ablation, monkeypatch):
    monkeypatch.setenv("EVO_AOR_ABLATION", str(tiny_ablation.path))
    monkeypatch.setenv("EVO_AOR_TARGET", "0.5")
    notebook = execute("ablation.ipynb")
    assert len(outputs(notebook, "image/png")) == 3
    text = "\n".join(outputs(notebook, "text/plain"))
    assert "single" in text and "islands" in text
    streams = "".join(o.get("text", "") for c in notebook.cells if c.cell_type == "code" for o in c.outputs)
    assert f"{tiny_ablation.path}: target 50%" in streams
    json.dumps(notebook)  # the executed notebook is still plain JSON
