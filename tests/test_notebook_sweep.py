"""notebooks/02_sweep_analysis.ipynb runs top to bottom (a real 8-run sweep on 2 processes)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


def test_sweep_analysis_notebook_runs(tmp_path, monkeypatch):
    nb = nbformat.read(ROOT / "notebooks" / "02_sweep_analysis.ipynb", as_version=4)
    monkeypatch.setenv("ISAC_SIM_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    assert (tmp_path / "smoke" / "summary.parquet").is_file()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert os.path.isfile(tmp_path / "smoke" / "report.md")
