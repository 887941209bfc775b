"""notebooks/01_quickstart.ipynb runs top to bottom on scenes/smoke.yaml (nbclient) and prints
what the run folders hold.

nbclient raises on the first cell that fails, so executing is the "no error" check; the
assertions below check what the notebook shows against the metrics.json files it wrote.
"""

import json
import re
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
    assert (tmp_path / "out" / "weak" / "report.md").is_file()
    base = json.loads((tmp_path / "out" / "base" / "metrics.json").read_text())
    weak = json.loads((tmp_path / "out" / "weak" / "metrics.json").read_text())
    # the printed comparison table holds the p90 of each estimator of both runs
    assert "p90 @-10 dBm" in outputs
    shown = {m.group(1): (float(m.group(2)), float(m.group(3))) for m in
             re.finditer(r"^(radio|vo|fused|smoothed)\s+(\d+\.\d{3})\s+(\d+\.\d{3})$", outputs,
                         re.M)}
    assert set(shown) == {"radio", "vo", "fused", "smoothed"} & set(base)
    for name, (a, b) in shown.items():
        assert a == pytest.approx(base[name]["p90_m"], abs=5e-4), name
        assert b == pytest.approx(weak[name]["p90_m"], abs=5e-4), name
    assert weak["radio"]["p90_m"] > base["radio"]["p90_m"]   # weaker links, worse fixes
    # the metrics table rendered as Markdown shows the base run's radio ATE
    md = "".join(o.get("data", {}).get("text/markdown", "") for c in nb.cells
                 if c.cell_type == "code" for o in c.get("outputs", []))
    row = next(line for line in md.splitlines() if line.startswith("| radio |"))
    assert "ATE RMSE [m]" in md and f"| {base['radio']['ate_rmse_m']:.3f} |" in row
