"""notebooks/01_quickstart.ipynb runs top to bottom on scenes/smoke.yaml (nbclient)."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


def test_quickstart_notebook_executes(tmp_path, monkeypatch):
    pytest.importorskip("ipykernel")
    monkeypatch.setenv("ISAC_NOTEBOOK_OUT", str(tmp_path / "out"))
    monkeypatch.setenv("ISAC_NOTEBOOK_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(ROOT / "notebooks" / "01_quickstart.ipynb", as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                      for o in c.get("outputs", []))
    assert "p90 @-10 dBm" in outputs
    assert (tmp_path / "out" / "base" / "metrics.json").is_file()
    assert (tmp_path / "out" / "weak" / "report.md").is_file()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
