"""isac_sim.geometry.errors and the libraries' input errors built on it."""

from __future__ import annotations

import pytest

import fusion
import vo
from isac_sim.geometry.errors import EnvironmentProblem, InputError, IsacError


def test_input_error_is_a_value_error_with_one_line_message():
    e = InputError("vo.path", "no such file", "check the path")
    assert isinstance(e, IsacError) and isinstance(e, ValueError)
    assert (e.field, e.problem, e.fix) == ("vo.path", "no such file", "check the path")
    assert str(e) == "vo.path: no such file (fix: check the path)"
    assert str(InputError("x", "bad")) == "x: bad"
    assert not issubclass(EnvironmentProblem, InputError) and issubclass(EnvironmentProblem, IsacError)


def test_vo_input_error_is_an_input_error():
    e = vo.VOInputError("model.kind", "unknown kind", "use clstm")
    assert isinstance(e, InputError) and isinstance(e, ValueError)
    assert str(e) == "model.kind: unknown kind (fix: use clstm)"


@pytest.mark.parametrize("cls, field", [
    (fusion.FusionInputError, "fusion input"), (fusion.InconsistentRatesError, "time stamps"),
    (fusion.NoOverlapError, "time span"), (fusion.NotPositiveDefiniteError, "covariance"),
    (fusion.UnknownMeasurementError, "measurement"), (fusion.TrajectoryFileError, "VO file"),
])
def test_fusion_errors_are_input_errors_with_a_field(cls, field):
    e = cls("the problem", "the fix")
    assert isinstance(e, fusion.FusionInputError) and isinstance(e, InputError)
    assert (e.field, e.problem, e.fix) == (field, "the problem", "the fix")
    assert str(e) == f"{field}: the problem (fix: the fix)"
    assert cls("p", "f", field="a.txt:3").field == "a.txt:3"
    with pytest.raises(InputError):
        raise e


def test_trajectory_file_error_factory_takes_the_input_error_order():
    e = fusion.TrajectoryFileError.at("f.txt:2", "bad", "fix it")
    assert isinstance(e, fusion.TrajectoryFileError)
    assert (e.field, e.problem, e.fix) == ("f.txt:2", "bad", "fix it")
