"""The notebooks run: their code cells in order, in one namespace, as a kernel runs them."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def _run(name: str) -> dict:
    cells = json.loads((NOTEBOOKS / name).read_text())["cells"]
    source = "\n\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
    namespace: dict = {"__name__": "__main__"}
    exec(compile(source, name, "exec"), namespace)  # noqa: S102 - the notebook is this repository's own
    return namespace


def test_the_quickstart_notebook_reorients_the_object_with_the_shipped_policy(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the notebook writes its GIF into the working directory
    ns = _run("quickstart.ipynb")
    results = ns["results"]
    assert results.num_episodes == 1
    # policies/bi_reorient succeeds in 32 of 32 evaluation episodes (policies/bi_reorient/eval.json)
    assert results.metrics["success"][0] == 1.0
    assert results.metrics["orientation_error_deg"][0] < 3.4  # the paper's figure
    assert ns["strip"].max() > 0  # the sensors press on the object: the images are not blank
    assert (tmp_path / "reorient.gif").stat().st_size > 0
    assert np.isfinite(results.metrics["translation_error_mm"]).all()
