"""vo.data: relative-pose labels against hand-built poses, KITTI folders, sub-sequence batches."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tests.vo_kitti_fixture import write_sequence
from isac_sim.geometry.lie import (chain, matrix_to_vector, relative_pose_vectors, relative_poses,
                                   vector_to_matrix)
from vo import VOInputError
from vo.data import SequenceSet, find_sequences, hflip_labels, read_kitti_sequence
from vo.preprocess import PreprocessConfig, Preprocessor


def _pose(yaw_deg, t, axis="z"):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler(axis, yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def test_labels_across_plus_minus_180_deg():
    # heading 179 deg then -179 deg: a 2 deg turn, not -358 deg (Euler subtraction's bug)
    T = np.stack([_pose(179.0, [1.0, 2.0, 0.0]), _pose(-179.0, [1.5, 2.5, 0.0]),
                  _pose(-170.0, [1.5, 2.5, 0.0])])
    v = relative_pose_vectors(T)
    np.testing.assert_allclose(v[0, 3:], [0, 0, np.radians(2.0)], atol=1e-12)
    np.testing.assert_allclose(v[1, 3:], [0, 0, np.radians(9.0)], atol=1e-12)
    # translation in the frame of the earlier camera: R(179)^T [0.5, 0.5, 0]
    c, s = np.cos(np.radians(179)), np.sin(np.radians(179))
    np.testing.assert_allclose(v[0, :3], [c * 0.5 + s * 0.5, -s * 0.5 + c * 0.5, 0], atol=1e-12)
    np.testing.assert_allclose(v[1, :3], 0, atol=1e-12)
    # camera yaw is about its y axis (OpenCV: y down): a left turn is a negative r_y
    Tc = np.stack([_pose(0.0, [0, 0, 0], "y"), _pose(-5.0, [0, 0, 1.0], "y")])
    np.testing.assert_allclose(relative_pose_vectors(Tc)[0], [0, 0, 1.0, 0, np.radians(-5), 0],
                               atol=1e-12)


def test_labels_of_a_full_circle_drive():
    # a car driving a circle of radius 10 m in 36 steps: every step turns by exactly 10 deg
    n = 37
    ang = np.radians(np.arange(n) * 10.0)
    T = np.stack([_pose(np.degrees(a), [10 * np.sin(a), 10 * (1 - np.cos(a)), 0]) for a in ang])
    v = relative_pose_vectors(T)
    np.testing.assert_allclose(v[:, 5], np.radians(10.0), atol=1e-12)
    chord = 2 * 10 * np.sin(np.radians(5.0))
    np.testing.assert_allclose(np.linalg.norm(v[:, :3], axis=1), chord, atol=1e-12)
    np.testing.assert_allclose(chain(relative_poses(T), T[0]), T, atol=1e-9)


_rotvec = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3)
_trans = st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(_rotvec, _trans)
def test_vector_matrix_round_trip(r, t):
    v = np.array(t + r)
    if np.linalg.norm(v[3:]) >= np.pi:  # rotation vectors are unique below pi
        v[3:] *= 3.0 / np.linalg.norm(v[3:])
    np.testing.assert_allclose(matrix_to_vector(vector_to_matrix(v)), v, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(_rotvec, _trans)
def test_hflip_labels_equal_the_mirrored_motion(r, t):
    S = np.diag([-1.0, 1.0, 1.0, 1.0])
    T = vector_to_matrix(np.array(t + r))
    mirrored = S @ T @ S  # the motion seen in the mirrored camera
    np.testing.assert_allclose(hflip_labels(matrix_to_vector(T)), matrix_to_vector(mirrored),
                               atol=1e-9)


def test_read_kitti_sequence(tmp_path):
    T = write_sequence(tmp_path / "00", np.random.default_rng(0), n=12)
    seq = read_kitti_sequence(tmp_path / "00")
    assert len(seq) == 12 and seq.name == "00"
    np.testing.assert_allclose(seq.T_world_cam, T, atol=1e-12)
    np.testing.assert_allclose(seq.t_s, np.arange(12) * 0.1)
    np.testing.assert_allclose(seq.K, [[100, 0, 64], [0, 100, 32], [0, 0, 1]])
    imgs = seq.load_images()
    assert imgs.shape == (12, 64, 128, 3) and imgs.dtype == np.uint8
    np.testing.assert_allclose(seq.labels(), relative_pose_vectors(T))
    assert find_sequences(tmp_path) == [tmp_path / "00"]
    assert find_sequences(tmp_path / "00") == [tmp_path / "00"]


def test_real_kitti_layout_poses_beside(tmp_path):
    seq_dir = tmp_path / "dataset" / "sequences" / "07"
    write_sequence(seq_dir, np.random.default_rng(1), n=6)
    (tmp_path / "dataset" / "poses").mkdir()
    (seq_dir / "poses.txt").rename(tmp_path / "dataset" / "poses" / "07.txt")
    seq = read_kitti_sequence(seq_dir)
    assert seq.T_world_cam.shape == (6, 4, 4)
    assert find_sequences(tmp_path / "dataset") == [seq_dir]


def test_bad_folders_give_clear_errors(tmp_path):
    rng = np.random.default_rng(2)
    with pytest.raises(VOInputError, match="not a folder"):
        read_kitti_sequence(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(VOInputError, match="image_2"):
        read_kitti_sequence(tmp_path / "empty")
    # a missing frame in the middle
    write_sequence(tmp_path / "a", rng, n=8)
    (tmp_path / "a" / "image_2" / "000003.png").unlink()
    with pytest.raises(VOInputError, match="missing.*000003"):
        read_kitti_sequence(tmp_path / "a")
    # one pose too few
    write_sequence(tmp_path / "b", rng, n=8)
    lines = (tmp_path / "b" / "poses.txt").read_text().splitlines()
    (tmp_path / "b" / "poses.txt").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(VOInputError, match="7 poses but .* 8 frames"):
        read_kitti_sequence(tmp_path / "b")
    # no poses at all: fine for inference, an error for training
    write_sequence(tmp_path / "c", rng, n=8)
    (tmp_path / "c" / "poses.txt").unlink()
    assert read_kitti_sequence(tmp_path / "c", require_poses=False).T_world_cam is None
    with pytest.raises(VOInputError, match="no poses.txt"):
        read_kitti_sequence(tmp_path / "c")
    # time stamps that do not match
    write_sequence(tmp_path / "d", rng, n=8)
    (tmp_path / "d" / "times.txt").write_text("0\n0.1\n")
    with pytest.raises(VOInputError, match="2 time stamps"):
        read_kitti_sequence(tmp_path / "d")
    # a broken image file
    write_sequence(tmp_path / "e", rng, n=8)
    (tmp_path / "e" / "image_2" / "000002.png").write_bytes(b"not a png")
    with pytest.raises(VOInputError, match="cannot be read"):
        read_kitti_sequence(tmp_path / "e").load_images()
    # a pose line with the wrong count of numbers
    write_sequence(tmp_path / "f", rng, n=8)
    (tmp_path / "f" / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n" * 8)
    with pytest.raises(VOInputError, match="11 numbers"):
        read_kitti_sequence(tmp_path / "f")
    with pytest.raises(VOInputError, match="no KITTI sequence"):
        find_sequences(tmp_path / "empty")


def test_sequence_set_batches(tmp_path):
    rng = np.random.default_rng(3)
    for i in range(2):
        write_sequence(tmp_path / f"{i:02d}", rng, n=15)
    pre = Preprocessor(PreprocessConfig(image_size=(64, 128)))
    ds = SequenceSet.from_folders([tmp_path / "00", tmp_path / "01"], pre)
    pre.fit_mean(ds.frames)
    assert ds.num_pairs == 28
    plan = ds.epoch_batches(np.random.default_rng(0), batch_size=3, min_len=2, max_len=5)
    assert sum(len(items) * L for items, L in plan) >= 28
    assert all(2 <= L <= 5 and len(items) == 3 for items, L in plan)
    items, L = plan[0]
    x, y = ds.batch(items, L)
    assert x.shape == (3, L + 1, 3, 64, 128) and y.shape == (3, L, 6)
    for b, (i, s) in enumerate(items):
        np.testing.assert_allclose(y[b], ds.labels[i][s:s + L])
        np.testing.assert_allclose(x[b] + pre.mean_rgb.reshape(1, 3, 1, 1),
                                   ds.frames[i][s:s + L + 1].astype(np.float32), atol=1e-6)
    flip = np.array([True, False, False])
    xf, yf = ds.batch(items, L, flip=flip)
    np.testing.assert_allclose(xf[0], x[0][..., ::-1])
    np.testing.assert_allclose(yf[0], hflip_labels(y[0]))
    np.testing.assert_allclose(xf[1:], x[1:])
    tiles = ds.tiled_windows(5)
    assert sum(L for *_, L in tiles) == 28
    with pytest.raises(VOInputError, match="no sequence has"):
        ds.epoch_batches(np.random.default_rng(0), batch_size=2, min_len=20, max_len=20)


def test_prepared_frames_cache(tmp_path):
    write_sequence(tmp_path / "00", np.random.default_rng(4), n=6)
    pre = Preprocessor(PreprocessConfig(image_size=(64, 128)))
    a = SequenceSet.from_folders([tmp_path / "00"], pre)
    cached = list((tmp_path / "00" / ".vo_prep").glob("*.npy"))
    assert len(cached) == 1
    b = SequenceSet.from_folders([tmp_path / "00"], pre)
    np.testing.assert_array_equal(a.frames[0], b.frames[0])
    # other preprocessing steps -> another cache entry, not the stale one
    c = SequenceSet.from_folders([tmp_path / "00"],
                                 Preprocessor(PreprocessConfig(image_size=(64, 128), smooth=False)))
    assert len(list((tmp_path / "00" / ".vo_prep").glob("*.npy"))) == 2
    assert not np.array_equal(a.frames[0], c.frames[0])
    np.testing.assert_allclose(a.frames[0].astype(np.float32),
                               pre.prepare(read_kitti_sequence(tmp_path / "00").load_images()),
                               atol=2e-3)  # float16 storage


def test_dataset_overrides_are_seeded_and_varied(tmp_path):
    from isac_sim.vo_data import DatasetSpec, sequence_overrides

    spec = DatasetSpec(sequences=3, seed=10, frames=100, speed_mps=(5.0, 12.0))
    a = [sequence_overrides(10 + i, spec, tmp_path) for i in range(3)]
    assert a == [sequence_overrides(10 + i, spec, tmp_path) for i in range(3)]  # reproducible
    assert [o["scene.seed"] for o in a] == [10, 11, 12] and [o["seed"] for o in a] == [10, 11, 12]
    speeds = [o["trajectory.speed_mps"] for o in a]
    assert len(set(speeds)) == 3 and all(5.0 <= v <= 12.0 for v in speeds)
    assert all(o["camera.lighting.variation"] is True for o in a)
    # long enough for the frames at cruise speed
    assert all(o["trajectory.length_m"] >= o["trajectory.speed_mps"] * 100 / 10 for o in a)
    from isac_sim.geometry import InputError

    with pytest.raises(InputError, match="speed"):
        DatasetSpec(speed_mps=(12.0, 5.0))


def test_vo_dataset_renders_a_tiny_kitti_sequence(tmp_path):
    from isac_sim.cli import main

    out = tmp_path / "ds"
    rc = main(["vo", "dataset", "--out", str(out), "--sequences", "1", "--seed", "4242",
               "--frames", "6", "--width", "128", "--height", "64", "--spp", "1",
               "--integrator", "albedo", "--quiet"])
    assert rc == 0
    seq = read_kitti_sequence(out / "00")
    assert len(seq) == 6 and seq.load_images().shape == (6, 64, 128, 3)
    lab = seq.labels()
    # the car drives forward (camera +z) from rest and does not roll
    assert (lab[:, 2] >= 0).all() and lab[-1, 2] > 0
    np.testing.assert_allclose(lab[:, 3], 0, atol=1e-6)
    import json

    man = json.loads((out / "dataset.json").read_text())
    assert man["sequences"][0]["seed"] == 4242 and man["sequences"][0]["frames"] == 6


def test_frame_strides_give_exact_composed_labels(tmp_path):
    rng = np.random.default_rng(8)
    write_sequence(tmp_path / "00", rng, n=14)
    pre = Preprocessor(PreprocessConfig(image_size=(64, 128)))
    ds = SequenceSet.from_folders([tmp_path / "00"], pre)
    pre.fit_mean(ds.frames)
    T = read_kitti_sequence(tmp_path / "00").T_world_cam
    for k_st in (2, 3):
        # independent truth: the relative pose of frames k, k + st from the absolute poses
        ref = np.array([relative_pose_vectors(T[[k, k + k_st]])[0] for k in range(len(T) - k_st)])
        np.testing.assert_allclose(ds.strided_labels(0, k_st), ref, atol=1e-5)
    plan = ds.epoch_batches(np.random.default_rng(1), batch_size=2, min_len=2, max_len=3,
                            strides=(1, 3))
    assert {len(it) for items, _ in plan for it in items} == {2, 3}
    items, L = next((items, L) for items, L in plan if len(items[0]) == 3)
    x, y = ds.batch(items, L)
    i, s, stride = items[0]
    np.testing.assert_allclose(x[0] + pre.mean_rgb.reshape(1, 3, 1, 1),
                               ds.frames[i][s:s + L * stride + 1:stride].astype(np.float32), atol=1e-6)
    np.testing.assert_allclose(y[0], ds.strided_labels(i, stride)[s:s + L * stride:stride])
    # every window fits: the last frame index is at most N - 1
    assert max(it[1] + L * (it[2] if len(it) > 2 else 1) for items, L in plan for it in items) <= 13
    # the default draws the same batches as before the option existed
    a = ds.epoch_batches(np.random.default_rng(2), batch_size=2, min_len=2, max_len=3)
    b = ds.epoch_batches(np.random.default_rng(2), batch_size=2, min_len=2, max_len=3, strides=(1,))
    assert a == b
    from vo.train import TrainConfig

    with pytest.raises(VOInputError, match="strides"):
        TrainConfig(strides=(0, 1))

