"""isac_sim.geometry.kitti: one KittiSequence and its reader (frames, poses, times, calib, json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from isac_sim.geometry.errors import InputError
from isac_sim.geometry.kitti import find_sequences, read_kitti_sequence, read_times
from isac_sim.geometry.lie import relative_pose_vectors, se3
from tests.vo_kitti_fixture import write_sequence


@pytest.fixture()
def seq_dir(tmp_path):
    T = write_sequence(tmp_path / "seqs" / "00", np.random.default_rng(0), n=8)
    return tmp_path / "seqs" / "00", T


def test_reads_frames_poses_times_and_calib(seq_dir):
    f, T = seq_dir
    s = read_kitti_sequence(f)
    assert len(s) == 8 and s.name == "00" and s.camera == "image_2"
    assert [p.name for p in s.image_paths] == [f"{k:06d}.png" for k in range(8)]
    np.testing.assert_array_equal(s.T_world_cam, T)     # %.18e round-trips exactly
    np.testing.assert_allclose(s.t_s, np.arange(8) * 0.1)
    np.testing.assert_allclose(s.K, [[100, 0, 64], [0, 100, 32], [0, 0, 1]])
    assert set(s.calib) == {"P2"} and s.info == {}
    np.testing.assert_array_equal(s.labels(), relative_pose_vectors(T))
    assert s.load_images([0, 3]).shape == (2, 64, 128, 3)
    np.testing.assert_array_equal(s.world_poses(), T)   # no sequence.json: first camera's frame


def test_world_poses_from_sequence_json(seq_dir):
    f, T = seq_dir
    T0 = se3(np.eye(3), [1.0, 2.0, 1.5])
    (f / "sequence.json").write_text(json.dumps({"T_world_cam0": T0.tolist()}))
    s = read_kitti_sequence(f)
    np.testing.assert_array_equal(s.T_world_cam0, T0)
    np.testing.assert_array_equal(s.world_poses(), T0[None] @ T)


def test_without_frames_the_pose_and_time_counts_are_checked(seq_dir):
    f, _ = seq_dir
    s = read_kitti_sequence(f, frames=False, require_times=True, require_calib=True)
    assert s.image_paths == [] and len(s) == 8
    (f / "times.txt").write_text("0\n0.1\n")
    with pytest.raises(InputError, match="2 time stamps but poses.txt has 8 poses"):
        read_kitti_sequence(f, frames=False)
    (f / "calib.txt").unlink()
    with pytest.raises(InputError, match="no calib.txt"):
        read_kitti_sequence(f, frames=False, require_calib=True)


def test_rejections_use_the_callers_error(seq_dir):
    class MyError(InputError):
        pass

    f, _ = seq_dir
    (f / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 -1 0\n" * 8)
    with pytest.raises(MyError, match="reflection") as e:
        read_kitti_sequence(f, error=MyError)
    assert e.value.field == f"{f / 'poses.txt'}:1"
    (f / "poses.txt").unlink()
    with pytest.raises(MyError, match="no poses.txt"):
        read_kitti_sequence(f, error=MyError)
    s = read_kitti_sequence(f, require_poses=False, error=MyError)
    with pytest.raises(MyError, match="no ground-truth poses"):
        s.labels()
    (f / "image_2" / "000003.png").unlink()
    with pytest.raises(MyError, match="missing.*000003"):
        read_kitti_sequence(f, require_poses=False, error=MyError)


def test_times_and_find_sequences(seq_dir, tmp_path):
    f, _ = seq_dir
    (f / "times.txt").write_text("# t\n0.0\n\n0.25\n")
    np.testing.assert_array_equal(read_times(f / "times.txt"), [0.0, 0.25])
    (f / "times.txt").write_text("0.0 1.0\n")
    with pytest.raises(InputError) as e:
        read_times(f / "times.txt")
    assert e.value.field == f"{f / 'times.txt'}:1"
    assert find_sequences(f.parent) == [f] and find_sequences(f) == [f]
    with pytest.raises(InputError, match="no KITTI sequence"):
        find_sequences(tmp_path / "seqs" / "00" / "image_2")
