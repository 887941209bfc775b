"""isac_sim.vo_data (``isac-sim vo dataset``): what an installed package needs to run it."""

from __future__ import annotations

from pathlib import Path

from isac_sim.vo_data import DEFAULT_SCENARIO


def test_the_packaged_base_scenario_is_the_flagship_one():
    """``vo dataset`` reads its base scenario from inside the package (an installed wheel has
    no scenes/ folder); it must stay the same file as scenes/default.yaml."""
    root = Path(__file__).resolve().parents[1]
    assert DEFAULT_SCENARIO.read_bytes() == (root / "scenes" / "default.yaml").read_bytes()


def test_datasets_and_training_work_folders_default_to_the_user_cache(monkeypatch, tmp_path):
    """Long-lived VO data lives outside the checkout: ${XDG_CACHE_HOME:-~/.cache}/isac-sim."""
    from isac_sim.vo_cli import default_workdir
    from isac_sim.vo_data import DatasetSpec, default_dataset_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    base = tmp_path / "isac-sim"
    assert default_dataset_dir(DatasetSpec(seed=1000)) == base / "vo-datasets/seed1000-n10-f300"
    assert (default_dataset_dir(DatasetSpec(seed=1004, sequences=6, width=320, height=96))
            == base / "vo-datasets/seed1004-n6-f300-320x96")
    assert default_workdir("clstm") == base / "vo-train/clstm"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert default_workdir("deepvo") == Path.home() / ".cache/isac-sim/vo-train/deepvo"


def test_parallel_dataset_equals_serial_and_a_rerun_resumes(tmp_path):
    """Two worker processes render the same frames and poses as one process; a second run
    over a finished folder renders nothing."""
    import filecmp

    from isac_sim.vo_data import DatasetSpec, render_dataset

    spec = DatasetSpec(sequences=2, seed=77, frames=3, width=64, height=24, spp=1)
    serial = render_dataset(spec, tmp_path / "serial", progress=False, log=lambda *a: None)
    par = render_dataset(spec, tmp_path / "par", progress=False, log=lambda *a: None,
                         workers=2)
    for a, b in zip(serial, par):
        assert (a / "poses.txt").read_bytes() == (b / "poses.txt").read_bytes()
        pngs = sorted(p.name for p in (a / "image_2").glob("*.png"))
        assert len(pngs) == 3
        match, mismatch, errors = filecmp.cmpfiles(a / "image_2", b / "image_2", pngs,
                                                  shallow=False)
        assert mismatch == [] and errors == []
    said = []
    render_dataset(spec, tmp_path / "par", progress=False, log=said.append, workers=2)
    assert said == ["sequence 00 (seed 77): already there",
                    "sequence 01 (seed 78): already there"]
