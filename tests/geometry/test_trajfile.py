"""isac_sim.geometry.trajfile: KITTI / TUM round trips, missing-epoch hold, the validation rules
(rotations re-orthonormalised within 1e-3, rejected beyond) and every rejection path."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from isac_sim.geometry.errors import InputError
from isac_sim.geometry.lie import se3
from isac_sim.geometry.trajectory import Trajectory
from isac_sim.geometry.trajfile import (
    EXACT_TOL,
    ORTHONORMAL_TOL,
    detect_format,
    read_poses,
    read_kitti_poses_file,
    read_trajectory,
    read_tum_trajectory_file,
    write_kitti_poses_file,
    write_trajectory,
    write_tum_trajectory_file,
)

HYP = settings(max_examples=60, deadline=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])


def random_poses(rng: np.random.Generator, n: int, scale_m: float = 100.0) -> np.ndarray:
    return se3(Rotation.random(n, random_state=rng).as_matrix(),
               rng.uniform(-scale_m, scale_m, (n, 3)))


def kitti_line(T: np.ndarray) -> str:
    return " ".join(repr(float(x)) for x in T[:3, :].ravel())


# --------------------------------------------------------------------------------------------
# round trips


@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30),
       scale=st.sampled_from([1e-3, 1.0, 1e3, 1e6]))
def test_kitti_round_trip_random_se3(seed, n, scale):
    T = random_poses(np.random.default_rng(seed), n, scale)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "p.kitti"
        write_kitti_poses_file(f, T)
        back = read_kitti_poses_file(f)
        text = f.read_text()
    assert back.shape == (n, 4, 4)
    np.testing.assert_allclose(back, T, rtol=0, atol=1e-9 * max(scale, 1.0))
    # shortest repr round-trips exactly; the bottom row is rebuilt, not read
    assert np.array_equal(back, T)
    lines = text.splitlines()
    assert len(lines) == n and all(len(x.split(" ")) == 12 for x in lines)  # single spaces (evo)


@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30))
def test_tum_round_trip_random_se3(seed, n):
    rng = np.random.default_rng(seed)
    T = random_poses(rng, n)
    t = 1.7e9 + np.cumsum(rng.uniform(1e-3, 1.0, n))  # Unix-epoch-sized time stamps
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "p.tum"
        write_tum_trajectory_file(f, Trajectory(t, T))
        back = read_tum_trajectory_file(f)
    assert np.array_equal(back.t_s, t)
    np.testing.assert_allclose(back.T_world_body, T, rtol=0, atol=1e-9)


def test_tum_quaternion_order_is_scalar_last(tmp_path):
    # 90 deg about +z: q = (0, 0, sin 45, cos 45) in x y z w
    f = tmp_path / "a.tum"
    s = float(np.sqrt(0.5))
    f.write_text(f"0.5 1 2 3 0 0 {s!r} {s!r}\n")
    tr = read_tum_trajectory_file(f)
    np.testing.assert_allclose(tr.T_world_body[0, :3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
                               atol=1e-15)
    np.testing.assert_array_equal(tr.pos_m[0], [1, 2, 3])
    write_tum_trajectory_file(tmp_path / "b.tum", tr)
    vals = [float(x) for x in (tmp_path / "b.tum").read_text().split()]
    np.testing.assert_allclose(np.abs(vals[4:]), [0, 0, s, s], atol=1e-15)


def test_comments_and_blank_lines_are_skipped(tmp_path):
    T = random_poses(np.random.default_rng(1), 3)
    f = tmp_path / "c.kitti"
    f.write_text("# written by hand\n\n" + kitti_line(T[0]) + "\n   \n" + kitti_line(T[1])
                 + "\r\n# mid\n" + kitti_line(T[2]) + "\n\n")
    assert np.array_equal(read_kitti_poses_file(f), T)


# --------------------------------------------------------------------------------------------
# the rotation rule: as written when orthonormal to EXACT_TOL, nearest rotation within
# ORTHONORMAL_TOL, rejected beyond


@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 10), digits=st.integers(4, 9))
def test_rounded_rotations_are_accepted_and_re_orthonormalised(seed, n, digits):
    # the devkit prints six significant digits: such files pass, with exact rotations back
    T = random_poses(np.random.default_rng(seed), n)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "r.kitti"
        f.write_text("".join(" ".join(f"{v:.{digits}g}" for v in M[:3].ravel()) + "\n" for M in T))
        written = np.loadtxt(f, ndmin=2).reshape(-1, 3, 4)
        back = read_kitti_poses_file(f)
    R = back[:, :3, :3]
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    assert (np.linalg.det(R) > 0).all()
    np.testing.assert_allclose(R, T[:, :3, :3], atol=10 ** (1 - digits))
    np.testing.assert_array_equal(back[:, :3, 3], written[:, :, 3])  # translations as written
    # the nearest rotation (SVD polar factor): the closest orthonormal matrix to what is written
    U, _, Vt = np.linalg.svd(written[:, :, :3])
    np.testing.assert_allclose(R, U @ Vt, atol=1e-15)


def test_orthonormal_rotations_come_back_bit_for_bit(tmp_path):
    T = random_poses(np.random.default_rng(9), 20)
    dev = np.abs(np.swapaxes(T[:, :3, :3], 1, 2) @ T[:, :3, :3] - np.eye(3)).max()
    assert 0 < dev <= EXACT_TOL          # round-off only: not projected
    write_kitti_poses_file(tmp_path / "a.kitti", T)
    assert np.array_equal(read_kitti_poses_file(tmp_path / "a.kitti"), T)


@pytest.mark.parametrize("eps, ok", [(0.4e-3, True), (0.6e-3, False)])
def test_orthonormality_tolerance_is_the_documented_one(tmp_path, eps, ok):
    # R = diag(1 + eps, 1, 1): |R^T R - I| = 2 eps + eps^2
    f = tmp_path / "t.kitti"
    f.write_text(f"{1 + eps!r} 0 0 0 0 1 0 0 0 0 1 0\n")
    assert ORTHONORMAL_TOL == 1e-3
    if ok:
        np.testing.assert_allclose(read_kitti_poses_file(f)[0], np.eye(4), atol=0)
    else:
        with pytest.raises(InputError, match="not orthonormal"):
            read_kitti_poses_file(f)


def test_readers_raise_the_callers_error_class(tmp_path):
    class MyError(InputError):
        pass

    f = tmp_path / "x.kitti"
    f.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    for read in (read_kitti_poses_file, read_tum_trajectory_file, read_trajectory,
                 detect_format, read_poses):
        with pytest.raises(MyError) as e:
            read(f, error=MyError)
        assert e.value.field == f"{f}:1"


def test_read_poses_reads_either_format_once(tmp_path):
    T = random_poses(np.random.default_rng(5), 4)
    k, m = write_trajectory(tmp_path, "x", Trajectory(np.arange(4) * 0.5, T))
    fmt, t, TT = read_poses(k)
    assert fmt == "kitti" and t is None and np.array_equal(TT, T)
    fmt, t, TT = read_poses(m)
    assert fmt == "tum" and np.array_equal(t, np.arange(4) * 0.5)
    np.testing.assert_allclose(TT, T, atol=1e-12)
    with pytest.raises(InputError) as e:
        read_poses(k, format="euroc")
    assert e.value.field == "format"


# --------------------------------------------------------------------------------------------
# missing epochs


def test_kitti_holds_missing_epochs_tum_drops_them(tmp_path):
    rng = np.random.default_rng(2)
    T = random_poses(rng, 8)
    T[[0, 1, 3, 6, 7], :3, 3] = np.nan
    T[3, :3, :3] = np.nan  # a row may also lose its rotation
    t = 5.0 + np.arange(8) / 10.0
    k, m = write_trajectory(tmp_path / "run", "vo", Trajectory(t, T))
    assert (k, m) == (tmp_path / "run" / "vo.kitti", tmp_path / "run" / "vo.tum")
    kitti = read_kitti_poses_file(k)
    assert kitti.shape == (8, 4, 4)            # frame-aligned with ground truth
    for i, src in enumerate([2, 2, 2, 2, 4, 5, 5, 5]):  # lead: first valid; gaps: previous valid
        assert np.array_equal(kitti[i], T[src]), i
    tum = read_tum_trajectory_file(m)
    np.testing.assert_array_equal(tum.t_s, t[[2, 4, 5]])
    np.testing.assert_allclose(tum.T_world_body, T[[2, 4, 5]], atol=1e-12)


def test_writers_refuse_an_all_missing_trajectory(tmp_path):
    T = np.full((3, 4, 4), np.nan)
    with pytest.raises(ValueError):
        write_kitti_poses_file(tmp_path / "a.kitti", T)
    with pytest.raises(ValueError):
        write_tum_trajectory_file(tmp_path / "a.tum", Trajectory(np.arange(3.0), T))
    with pytest.raises(ValueError):
        write_trajectory(tmp_path, "x", Trajectory(np.arange(3.0), T))
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------------------------
# read_trajectory / detect_format


def test_read_trajectory_auto_and_kitti_timing(tmp_path):
    T = random_poses(np.random.default_rng(3), 5)
    k, m = write_trajectory(tmp_path, "gt", Trajectory(2.0 + np.arange(5) * 0.05, T))
    assert detect_format(k) == "kitti" and detect_format(m) == "tum"
    a = read_trajectory(k, rate_hz=20.0)
    np.testing.assert_allclose(a.t_s, np.arange(5) / 20.0, rtol=0, atol=0)
    assert np.array_equal(a.T_world_body, T)
    b = read_trajectory(k, format="kitti", rate_hz=4.0, t0_s=10.0)
    np.testing.assert_allclose(b.t_s, 10.0 + np.arange(5) * 0.25)
    c = read_trajectory(m)
    np.testing.assert_allclose(c.t_s, 2.0 + np.arange(5) * 0.05)
    np.testing.assert_allclose(c.T_world_body, T, atol=1e-12)
    with pytest.raises(InputError, match="12 numbers on the line; a TUM line has 8"):
        read_trajectory(k, format="tum")
    with pytest.raises(InputError) as e:
        read_trajectory(k, format="euroc")
    assert e.value.field == "format"
    with pytest.raises(InputError) as e:
        read_trajectory(k, rate_hz=0.0)
    assert e.value.field == "rate_hz"


# --------------------------------------------------------------------------------------------
# rejections: each names the file and line and says how to fix it


GOOD_KITTI = "1 0 0 0 0 1 0 0 0 0 1 0"
GOOD_TUM = "0.0 0 0 0 0 0 0 1"


@pytest.mark.parametrize("reader, text, line, problem", [
    ("kitti", f"{GOOD_KITTI}\n{GOOD_KITTI}\n1 0 0 0 0 1 0 0 0 0 1\n", 3, "11 numbers"),
    ("kitti", f"{GOOD_KITTI}\n1 0 0 0 0 1 0 0 0 0 1 0 5\n", 2, "13 numbers"),
    ("kitti", "1,0,0,0,0,1,0,0,0,0,1,0\n", 1, "1 number on the line"),
    ("kitti", f"{GOOD_KITTI}\n1 0 0 0 0 1 0 abc 0 0 1 0\n", 2, "'abc' is not a number"),
    ("kitti", f"{GOOD_KITTI}\n1 0 0 nan 0 1 0 0 0 0 1 0\n", 2, "nan or inf"),
    ("kitti", f"{GOOD_KITTI}\n1 0 0 0 0 1 0 0 0 0 1 1e999\n", 2, "nan or inf"),
    ("kitti", f"{GOOD_KITTI}\n1.001 0 0 0 0 1 0 0 0 0 1 0\n", 2, "not orthonormal"),
    ("kitti", f"{GOOD_KITTI}\n1.0006 0 0 0 0 1 0 0 0 0 1 0\n", 2, "= 0.0012 > 0.001"),
    ("kitti", "2 0 0 0 0 2 0 0 0 0 2 0\n", 1, "not orthonormal"),
    ("kitti", "1e300 0 0 0 0 1 0 0 0 0 1 0\n", 1, "not orthonormal"),
    ("kitti", f"# c\n{GOOD_KITTI}\n1 0 0 0 0 1 0 0 0 0 -1 0\n", 3, "reflection"),
    ("tum", f"{GOOD_TUM}\n0.1 0 0 0 0 0 0\n", 2, "7 numbers"),
    ("tum", f"{GOOD_TUM}\n0.1 0 0 0 0 0 0 1 9\n", 2, "9 numbers"),
    ("tum", f"{GOOD_TUM}\n0.1 0 0 0 0 0 0 one\n", 2, "'one' is not a number"),
    ("tum", f"{GOOD_TUM}\n0.1 0 0 0 0 0 0 1.01\n", 2, "quaternion norm 1.01"),
    ("tum", f"{GOOD_TUM}\n0.1 0 0 0 0 0 0 0\n", 2, "quaternion norm 0"),
    ("tum", f"{GOOD_TUM}\n0.1 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n", 3, "does not increase"),
    ("tum", f"{GOOD_TUM}\n0.2 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n", 3, "does not increase"),
    ("tum", f"{GOOD_TUM}\n0.1 0 0 inf 0 0 0 1\n", 2, "nan or inf"),
])
def test_bad_lines_name_file_and_line(tmp_path, reader, text, line, problem):
    f = tmp_path / f"bad.{reader}"
    f.write_text(text)
    read = read_kitti_poses_file if reader == "kitti" else read_tum_trajectory_file
    with pytest.raises(InputError) as e:
        read(f)
    assert e.value.field == f"{f}:{line}"
    assert problem in e.value.problem
    assert e.value.fix
    assert "\n" not in str(e.value)  # the CLI prints it as one line


def _file(name: str, data: str | bytes):
    def make(d: Path) -> Path:
        f = d / name
        f.write_bytes(data) if isinstance(data, bytes) else f.write_text(data)
        return f
    return make


@pytest.mark.parametrize("make, problem", [
    (lambda d: d / "missing.kitti", "no such file"),
    (lambda d: d, "is a folder"),
    (_file("e.kitti", ""), "holds no poses"),
    (_file("c.tum", "# only\n\n#comments\n  \n"), "holds no poses"),
    (_file("b.kitti", b"\xff\xfe\x00\x81 1 2\n"), "not a UTF-8 text file"),
])
@pytest.mark.parametrize("read", [read_kitti_poses_file, read_tum_trajectory_file,
                                  read_trajectory, detect_format])
def test_bad_files_name_the_file(tmp_path, make, problem, read):
    f = make(tmp_path)
    with pytest.raises(InputError) as e:
        read(f)
    assert e.value.field == str(f)
    assert problem in e.value.problem and e.value.fix


def test_nearly_unit_quaternion_is_renormalised(tmp_path):
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q_unit = q / np.linalg.norm(q)
    q_off = q_unit * (1 + 9e-4)  # inside the 1e-3 tolerance
    f = tmp_path / "q.tum"
    f.write_text("0 1 2 3 " + " ".join(repr(float(x)) for x in q_off) + "\n")
    R = read_tum_trajectory_file(f).T_world_body[0, :3, :3]
    np.testing.assert_allclose(R, Rotation.from_quat(q_unit).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)


def test_auto_rejects_other_column_counts(tmp_path):
    f = tmp_path / "x.txt"
    f.write_text("# header\n1 2 3 4 5 6 7\n")
    with pytest.raises(InputError) as e:
        read_trajectory(f)
    assert e.value.field == f"{f}:2" and "want 12 (KITTI) or 8 (TUM)" in e.value.problem


# --------------------------------------------------------------------------------------------
# parser properties: junk never escapes as another exception type


READERS = [read_kitti_poses_file, read_tum_trajectory_file, read_trajectory, detect_format]
junk_lines = st.lists(st.text(max_size=60), min_size=0, max_size=6)
number_tokens = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                          st.integers(-10**400, 10**400).map(str),
                          st.sampled_from(["nan", "-inf", "1e999", "0x1p3", "1_0", "+.5", "-"]))
number_lines = st.lists(number_tokens, min_size=0, max_size=14).map(" ".join)


def _read_all(text: str | bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "junk"
        if isinstance(text, bytes):
            f.write_bytes(text)
        else:
            f.write_text(text, encoding="utf-8", errors="surrogatepass")
        for read in READERS:
            try:
                read(f)
            except InputError:
                pass


@HYP
@given(lines=st.lists(st.one_of(st.text(max_size=60), number_lines), max_size=8))
def test_random_junk_raises_only_input_error(lines):
    _read_all("\n".join(lines))


@HYP
@given(data=st.binary(max_size=200))
def test_random_bytes_raise_only_input_error(data):
    _read_all(data)


@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), at=st.integers(0, 6),
       junk=st.text(alphabet=st.characters(blacklist_categories=["Cs"]), max_size=30))
def test_one_junk_line_in_a_good_file_is_named(seed, n, at, junk):
    # a junk line holding a letter word can never parse as a pose line
    at = min(at, n)
    T = random_poses(np.random.default_rng(seed), n)
    bad = " ".join(["1", "0", "zz" + junk.replace("\n", " ").replace("\r", " ")] + ["0"] * 9)
    lines = [kitti_line(x) for x in T]
    lines.insert(at, bad)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "p.kitti"
        f.write_text("\n".join(lines) + "\n", encoding="utf-8")
        with pytest.raises(InputError) as e:
            read_kitti_poses_file(f)
    assert e.value.field == f"{f}:{at + 1}"


@HYP
@given(row=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=16))
def test_random_number_rows_parse_or_raise_input_error(row):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "r.txt"
        f.write_text(" ".join(map(repr, row)) + "\n")
        try:
            tr = read_trajectory(f)
        except InputError as e:
            assert e.field == f"{f}:1"
            return
    # accepted: only a finite pose line of the right width, and then it is a proper pose
    assert len(row) in (8, 12) and np.isfinite(row).all()
    R = tr.T_world_body[0, :3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() <= 1e-12 and np.linalg.det(R) > 0


# --------------------------------------------------------------------------------------------
# optional: evo reads our files as we do (evo is GPL: test-only, never imported by the package)


def test_evo_reads_our_files(tmp_path):
    fi = pytest.importorskip("evo.tools.file_interface")
    rng = np.random.default_rng(4)
    T = random_poses(rng, 20)
    t = np.cumsum(rng.uniform(0.05, 0.2, 20))
    k, m = write_trajectory(tmp_path, "est", Trajectory(t, T))
    np.testing.assert_allclose(np.array(fi.read_kitti_poses_file(str(k)).poses_se3), T,
                               atol=1e-12)
    tum = fi.read_tum_trajectory_file(str(m))
    np.testing.assert_allclose(tum.timestamps, t, atol=0)
    np.testing.assert_allclose(np.array(tum.poses_se3), T, atol=1e-12)
