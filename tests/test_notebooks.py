"""Execute every notebook in notebooks/ with nbclient and check a marker line it prints.

The kernel is this interpreter (``sys.executable``, i.e. the venv's python even when the venv is
not activated): a kernelspec pointing at it is written to a temporary ``JUPYTER_PATH``, which
takes precedence over user and system kernelspecs. Each notebook runs in its own temporary
working directory, which it must leave empty (its files go to temporary folders or inline);
``RLJC_CACHE_DIR`` is shared by the session so SIFT runs at most once.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # an experiment, a notebook or a full fit per test

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
KERNEL = "rljc-jax-test-python"
CELL_TIMEOUT = 300  # seconds per cell

# notebook -> a line that its last cell prints when every assertion before it passed
MARKERS = {
    "01_quickstart.ipynb": "QUICKSTART OK",
    "02_inside_the_joint_tree.ipynb": "JOINT TREE OK",
    "03_action_dimensionality.ipynb": "SCALING OK",
}


@pytest.fixture(scope="session")
def notebook_env(tmp_path_factory, shared_cache_dir):
    """A kernelspec for ``sys.executable`` and the session's cache folder."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    (spec / "kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": "rljc-jax tests", "language": "python"})
    )
    return {"JUPYTER_PATH": str(root), "RLJC_CACHE_DIR": str(shared_cache_dir)}


def _outputs_text(nb) -> str:
    parts = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                parts.append(out.get("text", ""))
            elif "data" in out and "text/plain" in out["data"]:
                parts.append(out["data"]["text/plain"])
    return "".join(parts)


def test_markers_cover_every_notebook():
    assert sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")) == sorted(MARKERS)


@pytest.mark.parametrize("name", sorted(MARKERS))
def test_notebook_runs(name, notebook_env, tmp_path, monkeypatch):
    for k, v in notebook_env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    path = NOTEBOOKS / name
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), (
        f"{name} was committed with stored outputs; clear them"
    )
    # one extra cell proves which interpreter ran the notebook
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print('KERNEL', sys.executable)"))
    client = nbclient.NotebookClient(
        nb,
        kernel_name=KERNEL,
        timeout=CELL_TIMEOUT,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    t = time.perf_counter()
    client.execute()  # raises CellExecutionError (with the traceback) if a cell fails
    seconds = time.perf_counter() - t
    # a notebook writes into temporary folders only: its working folder is left as it was
    assert sorted(p.name for p in tmp_path.iterdir()) == [], f"{name} wrote into its folder"
    text = _outputs_text(nb)
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    assert MARKERS[name] in text, text[-2000:]
    assert f"KERNEL {sys.executable}" in text
    print(f"{name}: {seconds:.1f}s")
