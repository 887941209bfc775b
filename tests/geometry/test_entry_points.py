"""One KITTI pose file, three entry points: ``vo.method: file`` (fusion.read_vo_file),
``isac-sim eval-traj`` (isac_sim.metrics.eval_traj) and the vo library's sequence folders
(vo.data.read_kitti_sequence) accept and reject the same files, and read the same poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import fusion
from isac_sim.geometry.errors import InputError
from isac_sim.geometry.lie import se3
from isac_sim.geometry.trajfile import read_trajectory
from isac_sim.metrics import eval_traj
from tests.vo_kitti_fixture import write_sequence
from vo import VOInputError
from vo.data import read_kitti_sequence

N = 8


def _poses() -> np.ndarray:
    rng = np.random.default_rng(3)
    return se3(Rotation.random(N, random_state=rng).as_matrix(), rng.uniform(-50, 50, (N, 3)))


def _lines(T, fmt="{!r}", sep=" ") -> str:
    return "".join(sep.join(fmt.format(float(v)) for v in M[:3].ravel()) + "\n" for M in T)


def _bad_row(text: str, row: str, k: int = 2) -> str:
    lines = text.splitlines()
    lines[k] = row
    return "\n".join(lines) + "\n"


T = _poses()
EXACT = _lines(T)
CASES = {
    "exact": (EXACT, True),
    "six digits (devkit style)": (_lines(T, "{:.6g}"), True),
    "comments and blank lines": ("# est\n\n" + EXACT, True),
    "rotation off by 5e-4": (_bad_row(EXACT, "1.00025 0 0 1 0 1 0 2 0 0 1 3"), True),
    "rotation off by 2e-3": (_bad_row(EXACT, "1.001 0 0 1 0 1 0 2 0 0 1 3"), False),
    "reflection": (_bad_row(EXACT, "1 0 0 1 0 1 0 2 0 0 -1 3"), False),
    "nan": (_bad_row(EXACT, "1 0 0 nan 0 1 0 2 0 0 1 3"), False),
    "11 numbers": (_bad_row(EXACT, "1 0 0 1 0 1 0 2 0 0 1"), False),
    "commas": (_lines(T, sep=","), False),
    "not a number": (_bad_row(EXACT, "1 0 0 x 0 1 0 2 0 0 1 3"), False),
}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    f = tmp_path_factory.mktemp("seq") / "00"
    write_sequence(f, np.random.default_rng(0), n=N)
    return f


def _entry_points(folder, path):
    """Return ``{entry point: poses (N, 4, 4) or the InputError raised}``."""
    out = {}
    try:
        out["vo.method: file"] = fusion.read_vo_file(path, rate_hz=10.0)[1]
    except InputError as e:
        assert isinstance(e, fusion.TrajectoryFileError)
        out["vo.method: file"] = e
    try:
        eval_traj(path, path)
        out["eval-traj"] = read_trajectory(path).T_world_body
    except InputError as e:
        out["eval-traj"] = e
    (folder / "poses.txt").write_text(path.read_text())
    try:
        out["vo dataset"] = read_kitti_sequence(folder).T_world_cam
    except InputError as e:
        assert isinstance(e, VOInputError)
        out["vo dataset"] = e
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_one_file_passes_or_fails_alike_everywhere(folder, tmp_path, case):
    text, ok = CASES[case]
    path = tmp_path / "est.kitti"
    path.write_text(text)
    got = _entry_points(folder, path)
    if ok:
        first = got["vo.method: file"]
        for name, T_read in got.items():
            assert isinstance(T_read, np.ndarray), f"{name} rejected it: {T_read}"
            np.testing.assert_array_equal(T_read, first, err_msg=name)
        R = first[:, :3, :3]
        np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape),
                                   atol=1e-12)
    else:
        errs = list(got.values())
        for name, e in got.items():
            assert isinstance(e, InputError), f"{name} accepted it"
        # the same rule fired: the same line (the vo dataset reads its copy, poses.txt) and problem
        # (a reader that knows the format says what a KITTI line wants, auto-detection both)
        assert all(e.field.startswith((str(path), str(folder / "poses.txt"))) for e in errs)
        assert len({(e.field.rsplit(":", 1)[-1], e.problem.split(";")[0]) for e in errs}) == 1, \
            [str(e) for e in errs]
