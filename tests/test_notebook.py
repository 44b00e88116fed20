"""The notebook in diagrams/ runs end to end, headless, in a kernel of this Python."""

import json
import sys
from pathlib import Path

import ipykernel  # noqa: F401  (the kernel the notebook runs in: the test extra installs it)
import nbclient
import nbformat

NOTEBOOK = Path(__file__).resolve().parents[1] / "diagrams" / "quickstart.ipynb"


def test_quickstart_notebook_runs(tmp_path, monkeypatch):
    # A kernel of this interpreter, whatever `python` on PATH is: a kernelspec of our own.
    spec = tmp_path / "kernels" / "dozer_drake"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "dozer_drake", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(notebook, kernel_name="dozer_drake", timeout=600,
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o.get("text", "") for cell in notebook.cells if cell.cell_type == "code"
               for o in cell.outputs if o.output_type == "stream"]
    text = "".join(outputs)
    assert "world error max" in text and "matches the simulate() run" in text
    assert "SpoolValve at machine/valve" in text  # find_system by a path into the machine
    assert not [o for cell in notebook.cells if cell.cell_type == "code"
                for o in cell.outputs if o.output_type == "error"]
