"""``isac-sim render`` and the camera preview in ``isac-sim run``'s report (tiny frames)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from isac_sim.pipeline import build_context, run_scenario
from isac_sim.pipeline.camera import camera_stage, render_scenario
from isac_sim.scenario import load_scenario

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
    # no VO here (tiny frames of a straight 6 m drive): only the camera preview is under test
    scn = load_scenario(ROOT / "scenes" / "smoke.yaml",
                        TINY + [f"output.cache_dir={tmp_path}/c", "output.dir=" + str(tmp_path),
                                "vo=null"])
    res = run_scenario(scn, out=tmp_path / "run", progress=False, log=lambda *a, **k: None)
    rep = (res.run_dir / "report.md").read_text()
    assert "## Camera" in rep and "plots/camera_preview.png" in rep
    assert "6 preview frames" in rep   # without VO only the preview's frames are rendered
    assert (res.run_dir / "plots" / "camera_preview.png").stat().st_size > 0
    assert (res.run_dir / "plots" / "camera_preview.gif").stat().st_size > 0


def test_preview_reuses_the_whole_sequence_when_cached(tmp_path):
    scn = load_scenario(ROOT / "scenes" / "smoke.yaml",
                        TINY + [f"output.cache_dir={tmp_path}", "vo=null"])
    ctx = build_context(scn, progress=False, log=lambda *a, **k: None)
    assert render_scenario(scn, ctx=ctx, only_cached=True) is None
    sub = camera_stage(ctx)
    assert not sub.whole and len(sub.frames) == 6 == len(sub.preview_positions())
    full = render_scenario(scn, ctx=ctx, progress=False)
    again = camera_stage(ctx)
    assert again.whole and again.frames.key == full.key and len(full) > 6
    np.testing.assert_array_equal(again.preview_positions(), sub.preview)
    # a frame rendered alone equals the same epoch in the whole sequence (seeded by epoch)
    k = int(sub.preview[3])
    assert (sub.frames.image(3) == full.image(k)).all()
