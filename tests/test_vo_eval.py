"""VO evaluation: the KITTI metric on hand-built drifts (closed forms), combinations, ATE, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vo.evaluate import (ate_rmse, combine, errors_by_length, errors_by_speed, score_trajectory,
                         summary, table_markdown, MethodRun)
from vo.kitti_metrics import KITTI_LENGTHS_M, kitti_errors


def straight_camera(n: int, step_m: float) -> np.ndarray:
    """Camera poses (OpenCV axes) driving along +z, ``step_m`` a frame."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = np.arange(n) * step_m
    return T


def chain(T_rel):
    out = [np.eye(4)]
    for T in T_rel:
        out.append(out[-1] @ T)
    return np.stack(out)


def yaw(a):
    """Rotation about the camera's up axis (-y) by ``a`` [rad], as a 4x4."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0, -a, 0]).as_matrix()
    return T


# --------------------------------------------------------------------------------------------
# KITTI metric against closed forms


def test_constant_scale_error_gives_its_percentage():
    step = 0.5
    gt = straight_camera(2000, step)         # 999.5 m
    est = gt.copy()
    est[:, :3, 3] *= 1.01                    # every step 1 % long
    k = kitti_errors(gt, est)
    # segment from first to last: last is the first frame past L, i.e. L + step further on a
    # straight line; the error is 1 % of that distance over L
    n_per_L = [sum(1 for f in range(0, 2000, 10) if (f * step + L) / step + 1 <= 1999)
               for L in KITTI_LENGTHS_M]
    expect = sum(n * 0.01 * (L + step) / L for n, L in zip(n_per_L, KITTI_LENGTHS_M)) / sum(n_per_L)
    assert k.t_rel_pct == pytest.approx(expect * 100, rel=1e-9)
    assert k.t_rel_pct == pytest.approx(1.0, abs=0.005)
    assert k.r_rel_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    assert len(k.t_err) == sum(n_per_L)


def test_constant_yaw_rate_error_gives_known_r_rel():
    step, delta = 1.0, np.radians(0.01)     # 0.01 deg too much turn every frame
    n = 1200
    gt_rel = [np.eye(4) for _ in range(n - 1)]
    for T in gt_rel:
        T[2, 3] = step
    gt = chain(gt_rel)
    est = chain([T @ yaw(delta) for T in gt_rel])
    k = kitti_errors(gt, est)
    # the rotation error of a segment is (last - first) * delta exactly; last - first = L/step + 1
    frames = (k.length_m / step + 1)
    np.testing.assert_allclose(k.r_err, frames * delta / k.length_m, rtol=1e-9)
    expect = np.mean(frames * delta / k.length_m) * 180 / math.pi * 100
    assert k.r_rel_deg_per_100m == pytest.approx(expect, rel=1e-9)
    assert k.r_rel_deg_per_100m == pytest.approx(1.0, rel=0.01)   # 0.01 deg/m = 1 deg/100 m
    assert k.t_rel_pct > 0                # the arc also misplaces the end point


def test_zero_error_and_no_segments():
    gt = straight_camera(300, 1.0)
    k = kitti_errors(gt, gt.copy())
    assert k.t_rel_pct == 0 and k.r_rel_deg_per_100m == 0
    short = kitti_errors(gt[:50], gt[:50])
    assert math.isnan(short.t_rel_pct) and len(short.t_err) == 0


# --------------------------------------------------------------------------------------------
# ATE and combinations


def test_ate_after_se3_and_sim3():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 6, 200)
    gt = np.tile(np.eye(4), (200, 1, 1))
    gt[:, :3, 3] = np.c_[20 * np.sin(t), 0.5 * np.sin(3 * t), 30 * np.cos(0.5 * t)]
    R = Rotation.random(random_state=4).as_matrix()
    est = gt.copy()
    est[:, :3, 3] = 0.7 * gt[:, :3, 3] @ R.T + [3, -1, 2]
    a_sim, s = ate_rmse(gt, est, align="sim3")
    assert a_sim == pytest.approx(0.0, abs=1e-9) and s == pytest.approx(1 / 0.7, rel=1e-9)
    a_se3, _ = ate_rmse(gt, est, align="se3")
    assert a_se3 > 1.0
    noisy = est.copy()
    noisy[:, :3, 3] += rng.normal(0, 0.1, (200, 3))
    assert ate_rmse(gt, noisy, align="sim3")[0] == pytest.approx(0.1 / 0.7 * math.sqrt(3),
                                                                  rel=0.15)
    with pytest.raises(ValueError):
        ate_rmse(gt, est, align="bogus")


def test_score_trajectory_puts_both_in_first_frame():
    gt = straight_camera(400, 1.0)
    est = gt.copy()
    est[:, :3, 3] *= 1.02
    off = np.eye(4)
    off[:3, 3] = [100, 5, -7]
    s = score_trajectory(off @ gt, est)      # ground truth given in another world frame
    assert s.t_rel_pct == pytest.approx(2.0, rel=0.02)
    assert s.path_length_m == pytest.approx(399.0)
    assert s.n_frames == 400 and s.n_segments == len(s.kitti.t_err) > 0


def test_pooled_versus_mean_of_sequences():
    a = score_trajectory(straight_camera(1000, 1.0), _scaled(straight_camera(1000, 1.0), 1.01))
    b = score_trajectory(straight_camera(300, 1.0), _scaled(straight_camera(300, 1.0), 1.05))
    c = combine([a, b])
    # pooled: every segment weighs the same; a long sequence has many more
    na, nb = a.n_segments, b.n_segments
    assert c["pooled"]["t_rel_pct"] == pytest.approx(
        (a.t_rel_pct * na + b.t_rel_pct * nb) / (na + nb), rel=1e-12)
    assert c["mean_of_sequences"]["t_rel_pct"] == pytest.approx(
        (a.t_rel_pct + b.t_rel_pct) / 2, rel=1e-12)
    assert c["pooled"]["t_rel_pct"] < c["mean_of_sequences"]["t_rel_pct"]
    assert c["pooled"]["n_segments"] == na + nb and c["pooled"]["n_sequences"] == 2


def _scaled(T, s):
    T = T.copy()
    T[:, :3, 3] *= s
    return T


def test_errors_by_length_and_speed():
    gt = straight_camera(1000, 1.0)      # 10 m/s at 10 Hz
    s = score_trajectory(gt, _scaled(gt, 1.03))
    bl = errors_by_length([s.kitti])
    np.testing.assert_allclose(bl["length_m"], KITTI_LENGTHS_M)
    np.testing.assert_allclose(bl["t_rel_pct"], 3.0 * (np.array(KITTI_LENGTHS_M) + 1)
                               / np.array(KITTI_LENGTHS_M), rtol=1e-9)
    bs = errors_by_speed([s.kitti])
    # devkit speed: L / (0.1 s * (L + 2) frames), 9.80 ... 9.98 m/s: within 2 m/s of the 8 and
    # 10 m/s bins, not of 12
    L = np.array(KITTI_LENGTHS_M)
    np.testing.assert_allclose(np.unique(s.kitti.speed_mps), L / (0.1 * (L + 2)), rtol=1e-12)
    has = bs["speed_mps"][bs["n"] > 0]
    assert set(has) == {8.0, 10.0}
    assert bs["n"][bs["speed_mps"] == 10.0][0] == s.n_segments
    assert np.isnan(bs["t_rel_pct"][bs["n"] == 0]).all()


def test_summary_and_table():
    gt = straight_camera(400, 1.0)
    runs = []
    for seq, sc in (("00", 1.01), ("01", 1.03)):
        for m, extra in (("geometric_mono", 0.0), ("clstm", 0.01)):
            runs.append(MethodRun(seq, m, score_trajectory(gt, _scaled(gt, sc + extra)),
                                  1.0, 399.0, 1.0))
    summ = summary(runs)
    assert set(summ["sequences"]) == {"00", "01"}
    assert summ["combined"]["clstm"]["mean_of_sequences"]["t_rel_pct"] == pytest.approx(
        3.0, rel=0.02)
    table = table_markdown(summ, ["geometric_mono", "clstm"])
    lines = table.splitlines()
    assert "mono geometric" in lines[0] and "C-LSTM" in lines[0]
    assert any(l.startswith("| **mean of sequences**") for l in lines)
    assert any(l.startswith("| **pooled segments**") for l in lines)
    row00 = next(l for l in lines if l.startswith("| 00 |"))
    assert "1.0" in row00 and " / " in row00
    json.dumps(summ, default=float)


# --------------------------------------------------------------------------------------------
# the CLI, end to end on a tiny synthetic KITTI folder


def test_vo_eval_cli_end_to_end(tmp_path, capsys):
    from isac_sim.cli import main
    from tests.vo.test_api import write_kitti
    from tests.vo_synth import StreetWorld, default_K, drive_poses, render_sequence

    K = default_K()
    T = drive_poses(16, step_m=1.0, yaw_rate_rad=np.radians(0.3))
    left, right = render_sequence(StreetWorld(np.random.default_rng(5)), T, K, baseline_m=0.54)
    write_kitti(tmp_path / "data" / "00", K, T, left, right, height_m=1.65)
    out = tmp_path / "eval"
    rc = main(["vo", "eval", "--data", str(tmp_path / "data"), "--methods", "geometric_stereo",
               "geometric_mono", "--lengths-m", "5", "10", "--also-lengths-m", "3", "6",
               "--out", str(out), "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "stereo geometric" in printed and "pooled segments" in printed
    res = json.loads((out / "results.json").read_text())
    st = res["sequences"]["00"]["geometric_stereo"]
    assert st["t_rel_pct"] < 5.0 and st["n_segments"] > 0
    assert res["combined"]["geometric_mono"]["pooled"]["t_rel_pct"] is not None
    short = json.loads((out / "results_3-6m.json").read_text())
    assert short["lengths_m"] == [3.0, 6.0]
    assert short["sequences"]["00"]["geometric_stereo"]["n_segments"] > st["n_segments"]
    for f in ("table.md", "errors_vs_length.png", "errors_vs_speed.png",
              "geometric_mono/00.txt", "geometric_stereo/00.txt", "table_3-6m.md"):
        assert (out / f).exists()
    # the estimate file is a KITTI trajectory: eval-traj scores it
    rc = main(["eval-traj", str(tmp_path / "data" / "00" / "poses.txt"),
               str(out / "geometric_stereo" / "00.txt"), "--json"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out)
    assert {"t_rel_pct", "r_rel_deg_per_100m", "n_segments", "ate_rmse_m"} <= set(m)


def test_vo_eval_cli_bad_folder(tmp_path, capsys):
    from isac_sim.cli import main

    rc = main(["vo", "eval", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err
    (tmp_path / "empty").mkdir()
    rc = main(["vo", "eval", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert rc == 2


def test_vo_eval_reuse_rescoring(tmp_path, capsys):
    """--reuse re-scores saved estimates: same numbers as the run that made them."""
    from isac_sim.cli import main
    from tests.vo.test_api import write_kitti
    from tests.vo_synth import StreetWorld, default_K, drive_poses, render_sequence

    K = default_K()
    T = drive_poses(8, step_m=1.0)
    left, _ = render_sequence(StreetWorld(np.random.default_rng(6)), T, K)
    write_kitti(tmp_path / "data" / "00", K, T, left, height_m=1.65)
    a, b = tmp_path / "a", tmp_path / "b"
    args = ["vo", "eval", "--data", str(tmp_path / "data"), "--methods", "geometric_mono",
            "--lengths-m", "3", "--quiet"]
    assert main(args + ["--out", str(a)]) == 0
    assert main(args + ["--out", str(b), "--reuse", str(a)]) == 0
    ra = json.loads((a / "results.json").read_text())["sequences"]["00"]["geometric_mono"]
    rb = json.loads((b / "results.json").read_text())["sequences"]["00"]["geometric_mono"]
    assert ra.keys() == rb.keys()
    for k in ra:      # None: undefined (e.g. an SE(3) fit to a straight line)
        assert rb[k] == (None if ra[k] is None else pytest.approx(ra[k], rel=1e-12)), k
    assert ra["n_segments"] > 0
    assert main(args + ["--out", str(b), "--reuse", str(tmp_path / "nothing")]) == 2


def test_vo_eval_reuse_reruns_a_learned_method_made_with_another_checkpoint(tmp_path):
    from isac_sim.vo_eval import _checkpoint_sha256, _reused_runs
    from tests.vo.test_api import write_kitti
    from tests.vo_synth import StreetWorld, default_K, drive_poses, render_sequence

    K = default_K()
    T = drive_poses(6, step_m=1.0)
    left, _ = render_sequence(StreetWorld(np.random.default_rng(7)), T, K)
    write_kitti(tmp_path / "data" / "00", K, T, left, height_m=1.65)
    d = tmp_path / "old"
    (d / "clstm").mkdir(parents=True)
    (d / "clstm" / "00.txt").write_text((tmp_path / "data" / "00" / "poses.txt").read_text())
    rec = {"runtime_s": 1.0, "frames_per_s": 6.0, "availability": 1.0, "nees_mean": 6.0,
           "nees_median": 5.0}
    ckpt = tmp_path / "other.pt"
    ckpt.write_bytes(b"not the shipped model")
    for sha, reused in ((_checkpoint_sha256("clstm", {}), True), ("0" * 64, False)):
        (d / "results.json").write_text(json.dumps(
            {"sequences": {"00": {"clstm": rec}}, "checkpoint_sha256": {"clstm": sha}}))
        msgs = []
        runs, todo = _reused_runs(d, [tmp_path / "data" / "00"], ["clstm"], (3.0,), msgs.append,
                                  {"clstm": _checkpoint_sha256("clstm", {})})
        assert (len(runs) == 1 and todo == []) if reused else (runs == [] and todo == ["clstm"])
        assert ("another checkpoint" in " ".join(msgs)) != reused
    # the same old results with another checkpoint asked for now: run again
    (d / "results.json").write_text(json.dumps(
        {"sequences": {"00": {"clstm": rec}},
         "checkpoint_sha256": {"clstm": _checkpoint_sha256("clstm", {})}}))
    runs, todo = _reused_runs(d, [tmp_path / "data" / "00"], ["clstm"], (3.0,), print,
                              {"clstm": _checkpoint_sha256("clstm", {"clstm": str(ckpt)})})
    assert todo == ["clstm"]
