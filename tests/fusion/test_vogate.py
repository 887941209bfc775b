"""The VO gate (fusion/vogate.py): an isolated glitch is rejected, a change of motion that carries
on is not, and a rejected step is replaced by its rate-held reference with a covariance that
covers both readings of it (glitch or a real manoeuvre the increments cannot tell apart)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from fusion.gating import GateConfig
from fusion.motion import VOIncrements
from fusion.vogate import gate_vo_steps, without_rejected

DT, SPEED = 0.1, 10.0


def _stream(yaw_steps: np.ndarray, rng: np.random.Generator, std_t=0.02, std_r=0.002):
    """A VO stream at 10 Hz: each step 1 m forward (body x) and turning ``yaw_steps`` [rad],
    with white noise of the declared stds."""
    n = len(yaw_steps)
    T = np.tile(np.eye(4), (n, 1, 1))
    cov = np.tile(np.diag([std_t ** 2] * 3 + [std_r ** 2] * 3), (n, 1, 1))
    for k, dy in enumerate(yaw_steps):
        T[k, :3, :3] = Rotation.from_rotvec([0, 0, dy + rng.normal(0, std_r)]).as_matrix()
        T[k, :3, 3] = [SPEED * DT + rng.normal(0, std_t), rng.normal(0, std_t), 0.0]
    return VOIncrements(np.arange(n + 1) * DT, T, cov, np.ones(n, bool))


def test_an_isolated_heading_glitch_is_rejected_and_a_turn_that_carries_on_is_not():
    rng = np.random.default_rng(1)
    yaw = np.zeros(60)
    yaw[20] = np.deg2rad(10.0)              # a glitch: one step turns 10 deg more
    yaw[40:] = 0.05                         # a turn that starts and carries on (0.5 rad/s)
    recs = gate_vo_steps(_stream(yaw, rng), GateConfig())
    rejected = [r.measurement_id[1] for r in recs if not r.accepted]
    assert rejected == [20]


def test_a_rejected_step_is_replaced_by_its_rate_held_reference_with_both_readings_covered():
    rng = np.random.default_rng(2)
    yaw = np.zeros(30)
    yaw[10] = 0.3                           # a sharp corner in one step, or a glitch
    vo = _stream(yaw, rng)
    gate = GateConfig()
    recs = gate_vo_steps(vo, gate)
    assert [r.measurement_id[1] for r in recs if not r.accepted] == [10]
    out = without_rejected(vo, recs, gate)
    assert out.valid.all()                  # kept, not dropped to the constant-velocity model
    np.testing.assert_allclose(out.T_rel[10], vo.T_rel[9], atol=1e-12)   # equal step lengths
    # the step as VO reported it lies within one standard deviation of the replacement
    d = np.concatenate([vo.T_rel[10, :3, 3] - out.T_rel[10, :3, 3],
                        Rotation.from_matrix(vo.T_rel[10, :3, :3]).as_rotvec()
                        - Rotation.from_matrix(out.T_rel[10, :3, :3]).as_rotvec()])
    assert d @ np.linalg.solve(out.cov[10], d) <= 1.0 + 1e-9
    # ... and the replacement is no more certain than the reference it copies
    assert np.all(np.linalg.eigvalsh(out.cov[10] - vo.cov[9]) >= -1e-15)
    # accepted steps are untouched
    keep = np.arange(30) != 10
    np.testing.assert_array_equal(out.T_rel[keep], vo.T_rel[keep])
    np.testing.assert_array_equal(out.cov[keep], vo.cov[keep])


def test_a_rejected_first_step_without_a_reference_is_dropped():
    rng = np.random.default_rng(3)
    vo = _stream(np.zeros(10), rng)
    gate = GateConfig()
    recs = gate_vo_steps(vo, gate)
    recs[0] = replace(recs[0], accepted=False)
    out = without_rejected(vo, recs, gate)
    assert not out.valid[0] and out.valid[1:].all()
