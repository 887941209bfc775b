"""Sweep files: axis forms, grid expansion, and bad input caught before any run (no runs here)."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.geometry import InputError
from isac_sim.sweep.grid import expand_grid, plan_runs
from isac_sim.sweep.schema import load_sweep, parse_axis, parse_sweep

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "scenes" / "smoke.yaml"


def _sweep(tmp_path, **fields) -> Path:
    data = dict(name="t", base=str(SMOKE), seeds=1)
    data.update(fields)
    p = tmp_path / "sweep.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _plan(tmp_path, **fields):
    return plan_runs(load_sweep(_sweep(tmp_path, **fields)), tmp_path / "out")


# ------------------------------------------------------------------------------ axis forms
def test_axis_forms_match_numpy():
    assert parse_axis("a", [3, 1, 2])[0] == [3, 1, 2]
    v, lab = parse_axis("a", {"values": [[1], [1, 2]], "labels": [1, 2]})
    assert v == [[1], [1, 2]] and lab == [1, 2]
    assert parse_axis("a", {"start": 1, "stop": 7, "step": 2})[0] == [1, 3, 5, 7]  # stop kept
    assert parse_axis("a", {"start": 1, "stop": 8, "step": 2})[0] == [1, 3, 5, 7]
    assert parse_axis("a", {"start": 5, "stop": 1, "step": -2})[0] == [5, 3, 1]
    np.testing.assert_allclose(parse_axis("a", {"start": 0.0, "stop": 1.0, "step": 0.1})[0],
                               np.linspace(0, 1, 11), rtol=0, atol=1e-12)
    np.testing.assert_allclose(parse_axis("a", {"linspace": [10, 30], "num": 5})[0],
                               np.linspace(10, 30, 5), rtol=1e-12)
    log = parse_axis("a", {"logspace": [28e9, 280e9], "num": 3})[0]
    np.testing.assert_allclose(log, np.geomspace(28e9, 280e9, 3), rtol=1e-11)
    assert log[0] == 28e9 and log[-1] == 280e9  # end points exactly as written


@pytest.mark.parametrize("spec, words", [
    ([], "no values"),
    ({"values": []}, "no values"),
    (5, "single value"),
    ({"linspace": [1, 2], "num": 0}, "no values"),
    ({"logspace": [0, 10], "num": 3}, "positive"),
    ({"start": 0, "stop": 1, "step": 0}, "zero"),
    ({"start": 3, "stop": 1, "step": 1}, "no values"),
    ({"from": 1, "to": 2}, "unknown axis spec"),
    ({"values": [1, 2], "labels": [1]}, "as long as values"),
])
def test_bad_axis_specs(spec, words):
    with pytest.raises(InputError, match=words):
        parse_axis("axes.k", spec)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, 4), min_size=0, max_size=4))
def test_grid_is_the_cartesian_product_last_axis_fastest(lengths):
    axes = {f"k{i}": list(range(n)) for i, n in enumerate(lengths)}
    sw = parse_sweep(dict(name="t", base={"name": "x"}, axes=axes))
    pts = expand_grid(sw)
    want = list(itertools.product(*(range(n) for n in lengths)))
    assert len(pts) == math.prod(lengths) == sw.num_points
    assert [tuple(p.overrides[f"k{i}"] for i in range(len(lengths))) for p in pts] == want
    assert [p.index for p in pts] == list(range(len(pts)))


def test_zip_groups_vary_together(tmp_path):
    runs = _plan(tmp_path, axes={"radio.tx_power_dbm": [10.0, 20.0]},
                 zip=[{"radio.frequency_hz": [28e9, 30e9, 32e9],
                       "radio.bandwidth_hz": [100e6, 200e6, 400e6]}])
    assert len(runs) == 6
    pairs = {(r.labels["radio.frequency_hz"], r.labels["radio.bandwidth_hz"]) for r in runs}
    assert pairs == {(28e9, 100e6), (30e9, 200e6), (32e9, 400e6)}
    fs = [r.scenario["radio"]["frequency_hz"] for r in runs]
    assert fs == [28e9, 30e9, 32e9] * 2  # product order: axes first, zip group innermost


def test_seeds_forms_and_base_path(tmp_path):
    assert load_sweep(_sweep(tmp_path, seeds=3)).seeds == (1, 2, 3)  # from smoke.yaml's seed 1
    assert load_sweep(_sweep(tmp_path, seeds=[7, 3])).seeds == (7, 3)
    assert load_sweep(_sweep(tmp_path, seeds={"start": 10, "count": 2})).seeds == (10, 11)
    # a relative base is relative to the sweep file, not to the working directory
    (tmp_path / "base.yaml").write_text(SMOKE.read_text())
    sub = tmp_path / "deep"
    sub.mkdir()
    (sub / "s.yaml").write_text(yaml.safe_dump(dict(name="t", base="../base.yaml")))
    assert load_sweep(sub / "s.yaml").base["name"] == "smoke"
    (sub / "s.yaml").write_text(yaml.safe_dump(dict(name="t", base="base.yaml")))
    with pytest.raises(InputError, match="not found"):
        load_sweep(sub / "s.yaml")


def test_plan_runs_share_one_cache_and_differ_only_in_the_axes(tmp_path):
    runs = _plan(tmp_path, axes={"radio.measurement.detection_snr_db": [0.0, 6.0]}, seeds=2,
                 set={"output.plots": False})
    assert len(runs) == 4 and len({r.run_id for r in runs}) == 4
    caches = {r.scenario["output"]["cache_dir"] for r in runs}
    assert caches == {str((tmp_path / "out" / "cache").resolve())}
    assert all(r.scenario["output"]["plots"] is False for r in runs)
    assert [(r.point, r.seed) for r in runs] == [(0, 1), (0, 2), (1, 1), (1, 2)]
    assert [r.scenario["radio"]["measurement"]["detection_snr_db"] for r in runs] == \
        [0.0, 0.0, 6.0, 6.0]
    # a user's own cache folder is kept, so several sweeps can share traces
    runs = _plan(tmp_path, set={"output.cache_dir": str(tmp_path / "shared")})
    assert runs[0].scenario["output"]["cache_dir"] == str(tmp_path / "shared")
    # the same plan twice gives the same run ids (resume depends on it)
    assert [r.run_id for r in _plan(tmp_path, seeds=2)] == [r.run_id for r in
                                                            _plan(tmp_path, seeds=2)]


def test_labels_and_validated_values(tmp_path):
    two = yaml.safe_load(SMOKE.read_text())["radio"]["base_stations"]
    runs = _plan(tmp_path, axes={"radio.base_stations": {"values": [two[:1], two],
                                                         "labels": [1, 2]}})
    assert [r.labels["radio.base_stations"] for r in runs] == [1, 2]
    assert [len(r.scenario["radio"]["base_stations"]) for r in runs] == [1, 2]
    # YAML 1.1 reads 4.0e8 as a string; the label is the number the scenario holds
    p = tmp_path / "s.yaml"
    p.write_text(f"name: t\nbase: {SMOKE}\naxes:\n  radio.bandwidth_hz: [1.0e8, 4.0e8]\n")
    labels = [r.labels["radio.bandwidth_hz"] for r in plan_runs(load_sweep(p), tmp_path / "o")]
    assert labels == [1e8, 4e8]


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("fields, field, words", [
    (dict(axes={"radio.bandwidht_hz": [1e8]}), "axes.radio.bandwidht_hz",
     "did you mean radio.bandwidth_hz"),
    (dict(axes={"radoi.bandwidth_hz": [1e8]}), "axes.radoi.bandwidth_hz", "not a key of the scen"),
    (dict(axes={"radio.max_depth": [1, "deep"]}), "axes.radio.max_depth", "valid integer"),
    (dict(axes={"radio.bandwidth_hz": [1e8, -5.0]}), "axes.radio.bandwidth_hz", "-5.0"),
    (dict(axes={"radio.base_stations.5.position": [[0, 0, 10]]}),
     "axes.radio.base_stations.5.position", "not an index"),
    (dict(axes={"radio.bandwidth_hz": []}), "axes.radio.bandwidth_hz", "empty"),
    (dict(seeds=0), "seeds", "empty"),
    (dict(seeds=[1, -2]), "seeds", "not a seed"),
    (dict(seeds="many"), "seeds", "not a seed count"),
    (dict(zip=[{"radio.frequency_hz": [28e9, 30e9], "radio.bandwidth_hz": [1e8]}]), "zip[0]",
     "different lengths"),
    (dict(axes={"radio": [{}]}, set={"radio.tx_power_dbm": 3}), "radio", "overlaps"),
    (dict(axes={"radio.bandwidth_hz": [1e8, 1e8]}), "axes", "same scenario"),
    (dict(axes={"radio.bandwidth_hz": [2e10]}), "grid point 0", "half the carrier"),
    (dict(metrics=["ate_rmse_m"]), "metrics[0]", "block"),
    (dict(report={"plots": [{"metric": "radio.ate_rmse_m", "x": "radio.tx_power_dbm"}]}),
     "report.plots[0].x", "not an axis"),
    (dict(axis={"radio.bandwidth_hz": [1e8]}), "axis", "unknown key"),
])
def test_bad_sweeps_name_the_field_before_any_run(tmp_path, fields, field, words):
    with pytest.raises(InputError) as ei:
        _plan(tmp_path, **fields)
    assert field in ei.value.field, ei.value
    assert words in str(ei.value), ei.value
    assert "\n" not in str(ei.value)
    assert not (tmp_path / "out").exists()  # nothing written


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "isac_sim.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_cli_bad_axis_is_one_line_exit_2(tmp_path):
    f = _sweep(tmp_path, axes={"radio.bandwidht_hz": [1e8]})
    r = _cli("sweep", str(f), "--out", str(tmp_path / "out"), "--workers", "1")
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "axes.radio.bandwidht_hz" in r.stderr
    assert "fix:" in r.stderr
    assert not (tmp_path / "out").exists()


def test_cli_unreachable_dask_scheduler_is_one_line_exit_2(tmp_path):
    f = _sweep(tmp_path)
    t0 = time.perf_counter()
    r = _cli("sweep", str(f), "--out", str(tmp_path / "out"), "--dask", "tcp://127.0.0.1:9")
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "--dask" in r.stderr and "scheduler" in r.stderr
    assert time.perf_counter() - t0 < 120
    assert not (tmp_path / "out").exists()  # nothing started, nothing left behind


def test_cli_dry_run_lists_the_grid(tmp_path):
    r = _cli("sweep", str(ROOT / "scenes" / "sweeps" / "smoke.yaml"), "--dry-run",
             "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert "4 grid points x 2 seeds = 8 runs" in r.stdout
    assert r.stdout.count("point ") == 4
    assert not (tmp_path / "o").exists()


def test_report_of_a_non_sweep_folder_is_an_input_error(tmp_path):
    r = _cli("report", str(tmp_path))
    assert r.returncode == 2 and "neither a sweep folder" in r.stderr


def test_example_sweeps_validate(tmp_path):
    for f in sorted((ROOT / "scenes" / "sweeps").glob("*.yaml")):
        if f.name == "base_stations_x_vo.yaml":
            continue  # test_vo_sweep_validates
        sw = load_sweep(f)
        runs = plan_runs(sw, tmp_path / f.stem)
        assert len(runs) == sw.num_runs >= 2, f


def test_vo_sweep_validates(tmp_path):
    sw = load_sweep(ROOT / "scenes" / "sweeps" / "base_stations_x_vo.yaml")
    try:
        runs = plan_runs(sw, tmp_path / "o")
    except InputError as e:
        if "axes.vo.method" in e.field and "no such scenario key" in e.problem:
            pytest.skip("the scenario has no vo.method key yet (the VO section is being added)")
        raise
    assert len(runs) == 4 * 2 * 5
    assert {r.labels["vo.method"] for r in runs} == {"geometric_mono", "clstm"}
    assert sorted({r.labels["radio.base_stations"] for r in runs}) == [1, 2, 3, 4]
    assert sorted({len(r.scenario["radio"]["base_stations"]) for r in runs}) == [1, 2, 3, 4]
