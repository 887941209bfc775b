"""isac_sim.geometry.calib: KITTI calib.txt round trip, intrinsics, every rejection path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.geometry.calib import intrinsics, read_calib, write_calib
from isac_sim.geometry.errors import InputError


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-3, 1.0, 7e2, 1e6]))
def test_write_read_round_trip(tmp_path_factory, seed, scale):
    rng = np.random.default_rng(seed)
    mats = {n: rng.normal(0, scale, (3, 4)) for n in ("P0", "P1", "P2", "P3", "Tr")}
    f = tmp_path_factory.mktemp("c") / "calib.txt"
    write_calib(f, mats)
    back = read_calib(f)
    assert list(back) == list(mats)
    for n in mats:   # 13 significant digits
        np.testing.assert_allclose(back[n], mats[n], rtol=1e-12, atol=0)
    assert "-0.000000000000e+00" not in f.read_text()


def test_intrinsics_of_a_camera(tmp_path):
    K = np.array([[700.0, 0, 320], [0, 700.0, 96], [0, 0, 1]])
    P2 = np.c_[K, [0, 0, 0]]
    P3 = np.c_[K, [-700.0 * 0.54, 0, 0]]
    f = tmp_path / "calib.txt"
    f.write_text("# KITTI\n\nP2: " + " ".join(map(str, P2.ravel().tolist())) + "\nP3: "
                 + " ".join(map(str, P3.ravel().tolist())) + "\n")
    c = read_calib(f)
    np.testing.assert_array_equal(intrinsics(c, "image_2"), K)
    np.testing.assert_array_equal(intrinsics(c, "image_3"), K)
    assert intrinsics(c, "image_0") is None


@pytest.mark.parametrize("text, line, problem", [
    ("P0: 1 2 3\n", 1, "P0 has 3 numbers, want 12"),
    ("P0: " + "1 " * 12 + "\nno colon here\n", 2, "has 0 numbers"),
    ("P0: " + "1 " * 11 + "x\n", 1, "not a number"),
])
def test_bad_lines_name_file_and_line(tmp_path, text, line, problem):
    f = tmp_path / "calib.txt"
    f.write_text(text)
    with pytest.raises(InputError) as e:
        read_calib(f)
    assert e.value.field == f"{f}:{line}" and problem in e.value.problem and e.value.fix


def test_missing_file_and_error_factory(tmp_path):
    class MyError(InputError):
        pass

    with pytest.raises(MyError, match="no such file"):
        read_calib(tmp_path / "calib.txt", error=MyError)
