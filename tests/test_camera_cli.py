"""``isac-sim render`` and the camera preview in ``isac-sim run``'s report (tiny frames)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TINY = ["camera.width=64", "camera.height=32", "camera.spp=1", "camera.integrator=albedo",
        "trajectory.length_m=6"]


def _sets(items):
    out = []
    for s in items:
        out += ["--set", s]
    return out


def test_render_cli_writes_a_kitti_sequence(tmp_path):
    out = tmp_path / "seq"
    cmd = [sys.executable, "-m", "isac_sim.cli", "render", str(ROOT / "scenes" / "smoke.yaml"),
           "--out", str(out), "--quiet",
           *_sets(TINY + ["camera.stereo_baseline_m=0.3", f"output.cache_dir={tmp_path}/c"])]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    n = len((out / "times.txt").read_text().split())
    assert n > 5
    assert len(list((out / "image_2").glob("*.png"))) == n
    assert len(list((out / "image_3").glob("*.png"))) == n
    assert len((out / "poses.txt").read_text().strip().splitlines()) == n
    assert "stereo" in res.stdout and str(out) in res.stdout
    # the second time is a cache hit
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0 and "cache hit" in res.stdout


def test_render_cli_bad_input_is_one_line_exit_2(tmp_path):
    cmd = [sys.executable, "-m", "isac_sim.cli", "render", str(ROOT / "scenes" / "smoke.yaml"),
           "--out", str(tmp_path / "x"), "--quiet",
           *_sets(TINY + ["camera.textures={roof: thatch}"])]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "textures.roof" in res.stderr
    assert not (tmp_path / "x").exists()


def test_run_report_has_a_camera_preview(tmp_path):
    from isac_sim.run import run_scenario
    from isac_sim.scenario import load_scenario

    # no VO here (tiny frames of a straight 6 m drive): only the camera preview is under test
    scn = load_scenario(ROOT / "scenes" / "smoke.yaml",
                        TINY + [f"output.cache_dir={tmp_path}/c", "output.dir=" + str(tmp_path),
                                "vo=null"])
    res = run_scenario(scn, out=tmp_path / "run", progress=False, log=lambda *a, **k: None)
    rep = (res.run_dir / "report.md").read_text()
    assert "## Camera" in rep and "plots/camera_preview.png" in rep
    assert (res.run_dir / "plots" / "camera_preview.png").stat().st_size > 0
    assert (res.run_dir / "plots" / "camera_preview.gif").stat().st_size > 0


def test_preview_reuses_the_whole_sequence_when_cached(tmp_path):
    from isac_sim.camera import render_scenario
    from isac_sim.camera.preview import preview_sequence
    from isac_sim.run import stage_rng
    from isac_sim.scenario import load_scenario
    from isac_sim.trajectory import make_trajectory
    from isac_sim.world import build_world

    scn = load_scenario(ROOT / "scenes" / "smoke.yaml", TINY)
    world = build_world(scn.scene, seed=scn.seed, cache_dir=tmp_path)
    gt = make_trajectory(scn.trajectory, world, stage_rng(scn.seed, "trajectory"))
    kw = dict(cache_dir=tmp_path, world=world, gt=gt)
    assert render_scenario(scn, only_cached=True, **kw) is None
    sub = preview_sequence(scn, world, gt, cache_dir=tmp_path)
    assert sub.info["preview_subset"] and len(sub) == 6
    full = render_scenario(scn, progress=False, **kw)
    again = preview_sequence(scn, world, gt, cache_dir=tmp_path)
    assert again.key == full.key and len(again) == len(full) > 6
    # a frame rendered alone equals the same epoch in the whole sequence (seeded by epoch)
    k = sub.info["preview_frames"][3]
    assert (sub.image(3) == full.image(k)).all()
