"""notebooks/02_sweep_analysis.ipynb runs top to bottom (a real 8-run sweep on 2 processes).

nbclient raises on the first cell that fails, so executing is the "no error" check; the
assertions below check what the notebook shows against the sweep folder it wrote.
"""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


def test_sweep_analysis_notebook_runs(tmp_path, monkeypatch):
    nb = nbformat.read(ROOT / "notebooks" / "02_sweep_analysis.ipynb", as_version=4)
    monkeypatch.setenv("ISAC_SIM_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    assert (tmp_path / "smoke" / "report.md").is_file()
    df = pd.read_parquet(tmp_path / "smoke" / "summary.parquet")
    assert len(df) == 8 and (df["status"] == "ok").all()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    assert "4 grid points x 2 seeds = 8 runs" in text
    assert "runs executed on resume: 0" in text
    traced = int((~df["exec.trace_cache_hit"].astype(bool)).sum())
    assert f"traced: {traced} of 8 runs" in text
    # the printed radio-only p90 over all epochs, per grid point, recomputed from errors.parquet
    err = pd.read_parquet(tmp_path / "smoke" / "errors.parquet")
    err = err[err["estimator"] == "radio"].merge(df[["run_id", "radio.bandwidth_hz",
                                                     "radio.tx_power_dbm"]], on="run_id")
    want = err.groupby(["radio.bandwidth_hz", "radio.tx_power_dbm"])["error_m"].quantile(0.9)
    end = re.search(r"^Name: .*p90 over all epochs \[m\]", text, re.M).start()
    rows = text[:end].splitlines()[-len(want):]
    shown = [float(line.split()[-1]) for line in rows]     # pandas prints 6 digits
    np.testing.assert_allclose(shown, want.to_numpy(), rtol=1e-4)
