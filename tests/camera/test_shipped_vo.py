"""Are rendered frames good enough for visual odometry? (default scenario, default size)

Independent truth: the ground-truth camera poses. OpenCV's FAST corners are counted, and the
relative pose between consecutive frames is estimated with KLT tracks and the five-point
essential matrix (RANSAC) and compared with the true rotation and translation direction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from isac_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
PAIR_STARTS = (40, 120, 200, 280, 360)   # camera epochs spread over the route (of ~550)


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from isac_sim.pipeline.camera import render_scenario

    scn = load_scenario(ROOT / "scenes" / "default.yaml")
    frames = np.concatenate([[s, s + 1] for s in PAIR_STARTS])
    return render_scenario(scn, cache_dir=tmp_path_factory.mktemp("cache"), frames=frames,
                           progress=False)


def _gray(seq, k):
    import cv2

    return cv2.cvtColor(seq.image(k), cv2.COLOR_RGB2GRAY)


def test_default_frames_have_enough_features(seq):
    import cv2

    assert (seq.camera.width, seq.camera.height) == (640, 192)
    fast = cv2.FastFeatureDetector_create(threshold=20)
    orb = cv2.ORB_create(nfeatures=5000)
    n_fast = [len(fast.detect(_gray(seq, k))) for k in range(len(seq))]
    n_orb = [len(orb.detect(_gray(seq, k))) for k in range(len(seq))]
    assert np.median(n_fast) >= 300, n_fast
    assert np.median(n_orb) >= 300, n_orb


def test_essential_matrix_recovers_the_true_motion(seq):
    import cv2

    K = seq.camera.K
    rot_err, dir_err = [], []
    for k in range(0, len(seq), 2):
        a, b = _gray(seq, k), _gray(seq, k + 1)
        p0 = cv2.goodFeaturesToTrack(a, 2000, 0.01, 5)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None)
        ok = st.ravel() == 1
        E, inl = cv2.findEssentialMat(p0[ok], p1[ok], K, cv2.RANSAC, 0.999, 0.5)
        _, R, t, _ = cv2.recoverPose(E, p0[ok], p1[ok], K, mask=inl)
        T = np.linalg.inv(seq.T_world_cam[k + 1]) @ seq.T_world_cam[k]  # x_{k+1} = T x_k
        rot_err.append(np.degrees(Rotation.from_matrix(R @ T[:3, :3].T).magnitude()))
        tt = T[:3, 3] / np.linalg.norm(T[:3, 3])
        dir_err.append(np.degrees(np.arccos(np.clip(float(t.ravel() @ tt), -1, 1))))
    assert np.median(rot_err) < 0.5, rot_err
    assert np.median(dir_err) < 10.0, dir_err


@pytest.mark.parametrize("name", ["clstm", "deepvo"])
def test_shipped_learned_models_measure_the_default_worlds_motion(seq, name):
    """The shipped checkpoints on rendered frame pairs of scenes/default.yaml's world (a city
    no model was trained on): forward step and heading change against the ground truth."""
    from vo.learned import CHECKPOINT_DIR, load_model

    if not (CHECKPOINT_DIR / f"{name}.pt").exists():
        pytest.skip("shipped model missing")
    m = load_model(name)
    mean_fwd = float(m.model.target_mean[2])  # what a model that learned nothing would say
    fwd_err, yaw_err, mean_err = [], [], []
    for k in range(0, len(seq), 2):
        T_est, _ = m.predict(np.stack([seq.image(k), seq.image(k + 1)]))
        T = np.linalg.inv(seq.T_world_cam[k]) @ seq.T_world_cam[k + 1]  # camera k -> k+1
        fwd_err.append(abs(T_est[0][2, 3] - T[2, 3]) / max(T[2, 3], 0.1))
        mean_err.append(abs(mean_fwd - T[2, 3]) / max(T[2, 3], 0.1))
        yaw_err.append(np.degrees(Rotation.from_matrix(T_est[0][:3, :3] @ T[:3, :3].T).magnitude()))
    # measured (single pairs, the LSTM from a zero state): forward error median 3.2 % (C-LSTM),
    # 4.3 % (DeepVO), the training-mean predictor 20 %; heading error < 0.1 deg
    assert np.median(fwd_err) < 0.15, fwd_err
    assert np.median(fwd_err) < 0.7 * np.median(mean_err), (fwd_err, mean_err)
    assert np.median(yaw_err) < 0.5, yaw_err
