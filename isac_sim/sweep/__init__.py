"""Monte Carlo sweeps: grids of scenario overrides x seeds, on local processes or Dask.

Public API (what ``isac-sim sweep`` and ``isac-sim report`` call)::

    from isac_sim.sweep import load_sweep, run_sweep, write_report, read_summary
    res = run_sweep("scenes/sweeps/smoke.yaml", out="runs/sweeps/smoke", workers=2)
    res.summary            # pandas DataFrame, one row per (grid point, seed)

Submodules: :mod:`.schema` (the sweep file), :mod:`.grid` (expansion + validation against the
Scenario schema), :mod:`.worker` (the one task function), :mod:`.executors` (local processes,
Dask), :mod:`.storage` (folder layout, manifest, atomic writes), :mod:`.summary`,
:mod:`.aggregate` (statistics over seeds, plots, report.md), :mod:`.runner` (``run_sweep``).

Importing this package stays light (no numpy): local workers import it before pinning their
thread counts.
"""

from __future__ import annotations


def load_sweep(path, overrides=None):
    """See :func:`isac_sim.sweep.schema.load_sweep`."""
    from .schema import load_sweep as f  # noqa: PLC0415  # deferred: numpy (see above)

    return f(path, overrides)


def run_sweep(sweep, **kwargs):
    """See :func:`isac_sim.sweep.runner.run_sweep`."""
    from .runner import run_sweep as f  # noqa: PLC0415  # deferred: numpy, pandas (see above)

    return f(sweep, **kwargs)


def write_report(sweep_dir):
    """See :func:`isac_sim.sweep.aggregate.write_report`."""
    from .aggregate import write_report as f  # noqa: PLC0415  # deferred: numpy, pandas (see above)

    return f(sweep_dir)


def read_summary(sweep_dir):
    """See :func:`isac_sim.sweep.summary.read_summary`."""
    from .summary import read_summary as f  # noqa: PLC0415  # deferred: numpy, pandas (see above)

    return f(sweep_dir)


def plan_runs(sweep, sweep_dir):
    """See :func:`isac_sim.sweep.grid.plan_runs`."""
    from .grid import plan_runs as f  # noqa: PLC0415  # deferred: numpy (see above)

    return f(sweep, sweep_dir)


__all__ = ["load_sweep", "run_sweep", "write_report", "read_summary", "plan_runs"]
