"""isac_sim.pipeline's fusion and VO stages: simulator objects -> fusion inputs -> trajectories,
gate log and scores.

The radio measurements here are made with the simulator's own geometry
(:mod:`isac_sim.radio.models`, an implementation independent of fusion's models), so these tests
also check that the two agree on the angle conventions. No ray tracing: the links' LOS flags
and NLOS biases are drawn, as labels with a known truth.
"""

from dataclasses import asdict

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import ProcessNoise
from fusion.simulate import simulate_drive, simulate_vo
from isac_sim.camera.model import mount_transform
from isac_sim.geometry import InputError, Trajectory, pose_from_xyz_yaw, se3_inv, sionna_rotation
from isac_sim.metrics import compare
from isac_sim.pipeline.context import RunContext
from isac_sim.pipeline.fusion import fusion_stage, process_noise
from isac_sim.pipeline.fusion_inputs import MAX_ANGLE_STD_RAD, tight_measurements
from isac_sim.pipeline.radio import RadioResult, radio_trajectory
from isac_sim.pipeline.scoring import consistency, gate_scores, vo_step_nees
from isac_sim.pipeline.vo import (VOStageResult, chain_body, scale_covariance,
                                  vo_increments_from_camera, vo_stage)
from isac_sim.radio.measurements import SPEED_OF_LIGHT, PositionFixes, RadioMeasurements
from isac_sim.radio.models import aoa_local, range_m
from isac_sim.scenario import (SCALE_RW_BY_VO, CameraMount, FusionConfig, FusionProcessNoise,
                               parse_scenario)

BS = np.array([[-20.0, -30.0, 20.0], [60.0, -25.0, 25.0], [20.0, 50.0, 18.0]])
ROT = np.stack([sionna_rotation(np.arctan2(10 - p[1], 20 - p[0]), np.deg2rad(5), 0.0) for p in BS])
STD_TOA_S, STD_ANG = 1e-9, 0.01


def synthetic_radio(rng, gt: Trajectory, t_s, *, nlos_p=0.15):
    """RadioMeasurements of the drive ``gt`` at epochs ``t_s``: Gaussian errors, and NLOS links
    (flag los=False) with a positive range bias of 5-30 m and angle biases of 0.1-0.4 rad."""
    p = gt.interpolate(t_s).pos_m
    E, B = len(t_s), len(BS)
    rho = range_m(p[:, None, :], BS[None])
    th, ph = aoa_local(p[:, None, :], BS[None], ROT[None])
    los = rng.random((E, B)) >= nlos_p
    bias = np.where(los, 0.0, rng.uniform(5, 30, (E, B)))
    abias = np.where(los[..., None], 0.0, rng.uniform(0.1, 0.4, (E, B, 2)) * rng.choice([-1, 1], (E, B, 2)))
    f = np.full((E, B), 1.0)
    return RadioMeasurements(
        t_s=np.asarray(t_s, float), bs_names=("a", "b", "c"), bs_pos_m=BS, bs_rot=ROT,
        valid=np.ones((E, B), bool),
        toa_s=(rho + bias) / SPEED_OF_LIGHT + rng.normal(0, STD_TOA_S, (E, B)),
        aoa_theta_rad=th + abias[..., 0] + rng.normal(0, STD_ANG, (E, B)),
        aoa_phi_rad=np.angle(np.exp(1j * (ph + abias[..., 1] + rng.normal(0, STD_ANG, (E, B))))),
        aod_theta_rad=f * np.nan, aod_phi_rad=f * np.nan, std_toa_s=f * STD_TOA_S,
        std_aoa_theta_rad=f * STD_ANG, std_aoa_phi_rad=f * STD_ANG, corr_aoa=f * 0.0,
        std_aod_theta_rad=f * np.inf, std_aod_phi_rad=f * np.inf, corr_aod=f * 0.0,
        snr_db=f * 30, los=los, clock_offset_s=np.zeros(E), bias_m=bias)


def no_fixes(meas):
    E, B = meas.valid.shape
    return PositionFixes(meas.t_s, np.full((E, 3), np.nan), np.full((E, 3, 3), np.nan),
                         np.zeros(E, bool), np.zeros(E, int), np.zeros((E, B), bool),
                         np.full(E, np.nan), np.full(E, np.nan), np.zeros(E, int))


def drive():
    truth = simulate_drive(30.0)
    t = np.round(np.arange(0, 30.0 + 1e-9, 0.1), 3)
    i = truth.index(t)
    return truth, Trajectory(t, pose_from_xyz_yaw(truth.pos_m[i], truth.yaw_rad[i]))


def scenario(**fusion):
    return parse_scenario({"name": "t", "radio": {"base_stations": [
        {"name": "a", "position": [0, 0, 10]}]}, "fusion": fusion})


def context(scn, gt, *, known_z=None):
    """A run context without a world: what the VO and fusion stages read."""
    return RunContext(scenario=scn, cache_dir=None, world=None, gt=gt, ue=gt, known_z=known_z,
                      progress=False, log=lambda *a, **k: None)


def fuse(meas, fixes, vo_inc, gt, scn, *, known_z=None):
    """The fusion stage on synthetic radio and VO, as run_scenario calls it."""
    radio = RadioResult(table=None, trace_stats={}, meas=meas, fixes=fixes,
                        peb_m=np.full(len(meas.t_s), np.nan),
                        estimate=radio_trajectory(fixes.t_s, fixes.pos_m, fixes.valid),
                        use=("toa", "aoa"))
    vo = VOStageResult(vo_inc, chain_body(vo_inc, gt.T_world_body[0]), {"method": "simulated"})
    return fusion_stage(context(scn, gt, known_z=known_z), radio, vo)


def test_tight_measurements_match_the_radio_geometry():
    rng = np.random.default_rng(0)
    _, gt = drive()
    meas = synthetic_radio(rng, gt, gt.t_s[:5], nlos_p=0.0)
    meas.valid[1, 2] = False
    ms, ids = tight_measurements(meas, ("toa", "aoa"), known_z=1.5, height_std_m=0.2)
    assert len(ms) == 5 * 3 * 2 - 2 + 5 and ids.shape == (len(ms), 2)
    assert (1, 2) not in {tuple(i) for i in ids}
    x = np.zeros(9)
    for m, (e, b) in zip(ms, ids):
        x[0:3] = gt.pos_m[e]
        if b < 0:
            assert m.model.kind == "position" and m.z[0] == 1.5 and not m.track
            continue
        y = m.model.residual(m.z, m.model.h(x))
        sd = np.sqrt(np.diag(m.model.R))
        assert np.all(np.abs(y) < 5 * sd), (m.model.kind, y, sd)   # fusion's h == simulator's
        if m.model.kind == "toa":
            assert m.z[0] == pytest.approx(SPEED_OF_LIGHT * meas.toa_s[e, b])
            assert sd[0] == pytest.approx(SPEED_OF_LIGHT * STD_TOA_S)
    with pytest.raises(InputError, match="fusion.use"):
        tight_measurements(meas, ("rssi",))


def test_angle_without_information_is_not_fused_but_its_range_is():
    # the signal model reports an unobservable azimuth (std ~1e13 rad) for estimates at the
    # array's end-fire edge; fusing it made the innovation covariance singular (rcond 1e-32)
    rng = np.random.default_rng(1)
    _, gt = drive()
    meas = synthetic_radio(rng, gt, gt.t_s[:3], nlos_p=0.0)
    meas.std_aoa_phi_rad[1, 0] = 3.3e13
    meas.std_aoa_theta_rad[2, 1] = MAX_ANGLE_STD_RAD * 1.01
    ms, ids = tight_measurements(meas, ("toa", "aoa"))
    kinds = {(int(e), int(b), m.model.kind) for m, (e, b) in zip(ms, ids)}
    assert (1, 0, "aoa") not in kinds and (2, 1, "aoa") not in kinds
    assert (1, 0, "toa") in kinds and (2, 1, "toa") in kinds
    assert len(ms) == 3 * 3 * 2 - 2
    for m in ms:
        if m.model.kind == "aoa":
            assert np.linalg.cond(m.model.R) < 1e6


def test_fuse_gates_nlos_links_scored_against_labels():
    rng = np.random.default_rng(1)
    truth, gt = drive()
    meas = synthetic_radio(rng, gt, np.round(np.arange(0.05, 30, 0.2), 3))
    vo = simulate_vo(rng, truth, gt.t_s, scale_error=1.1)
    out = fuse(meas, no_fixes(meas), vo, gt, scenario(init={"scale_std": 0.3}), known_z=1.5)
    log = out.gate_log
    radio = log[log.bs.isin(["a", "b", "c"])]
    # every link's log row carries that link's true label
    for _, r in radio.sample(40, random_state=0).iterrows():
        assert r.los == bool(meas.los[r.epoch, "abc".index(r.bs)])
    s = gate_scores(log)["all"]
    assert s["precision"] > 0.85 and s["recall"] > 0.85, s
    m_f, m_s = compare(gt, out.fused), compare(gt, out.smoothed)
    assert m_f["p90_m"] < 0.5 and m_s["ate_rmse_m"] < m_f["ate_rmse_m"]
    assert out.info["scale_final"] == pytest.approx(1 / 1.1, abs=0.01)
    c = consistency(gt, out.result, times=out.fused.t_s)
    assert 1.0 < c["nees_pos"]["mean"] < 6.0, c
    # without the gate the NLOS links wreck the estimate
    open_scn = scenario(gate_probability=None, recover_after_s=None, init={"scale_std": 0.3})
    bad = fuse(meas, no_fixes(meas), vo, gt, open_scn, known_z=1.5)
    assert compare(gt, bad.fused)["p90_m"] > 3 * m_f["p90_m"]


def test_loose_mode_uses_position_fixes():
    rng = np.random.default_rng(3)
    truth, gt = drive()
    t = np.round(np.arange(0.05, 30, 0.2), 3)
    p = gt.interpolate(t).pos_m + rng.normal(0, 0.3, (len(t), 3))
    p[:, 2] = 1.5
    C = np.zeros((len(t), 3, 3))
    C[:, 0, 0] = C[:, 1, 1] = 0.09
    fixes = PositionFixes(t, p, C, np.ones(len(t), bool), np.full(len(t), 3),
                          np.zeros((len(t), 3), bool), np.full(len(t), np.nan), np.ones(len(t)),
                          np.ones(len(t), int))
    meas = synthetic_radio(rng, gt, t, nlos_p=0.0)
    out = fuse(meas, fixes, simulate_vo(rng, truth, gt.t_s), gt, scenario(mode="loose"),
               known_z=1.5)
    assert set(out.gate_log.kind) == {"position"}
    assert compare(gt, out.fused)["ate_rmse_m"] < 0.3      # better than the 0.42 m fixes
    # started from the radio: at the first fix, heading from the fixes' first 5 m
    fixes.valid[:3] = False
    out = fuse(meas, fixes, simulate_vo(rng, truth, gt.t_s), gt,
               scenario(mode="loose", init={"source": "radio"}), known_z=1.5)
    assert out.info["t0_s"] == pytest.approx(t[3])
    assert not out.fused.valid[:3].any() and out.fused.valid[3:].all()
    assert compare(gt, out.fused)["ate_rmse_m"] < 0.5


def test_vo_file_stage_camera_frame(tmp_path):
    """A noise-free camera-pose TUM file dead-reckons exactly onto ground truth."""
    _, gt = drive()
    Tbc = mount_transform(CameraMount(position_m=(1.0, 0.2, 0.3), pitch_deg=5.0))
    T = gt.T_world_body @ Tbc
    T = se3_inv(T[0]) @ T            # a SLAM file starts at its own origin
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    path = tmp_path / "vo.tum"
    path.write_text("\n".join(" ".join(repr(float(v)) for v in (t + 100.0, *M[:3, 3], *qq))
                              for t, M, qq in zip(gt.t_s, T, q)))
    scn = parse_scenario({"name": "t", "radio": {"base_stations": [{"name": "a", "position": [0, 0, 10]}]},
                          "camera": {"mount": {"position_m": [1.0, 0.2, 0.3], "pitch_deg": 5.0}},
                          "vo": {"method": "file", "path": str(path), "time_offset_s": -100.0}})
    vs = vo_stage(context(scn, gt), None)
    np.testing.assert_allclose(vs.trajectory.pos_m, gt.pos_m, atol=1e-6)
    assert compare(gt, vs.trajectory)["ate_rmse_m"] < 1e-6
    bad = scn.model_copy(update={"vo": scn.vo.model_copy(update={"time_offset_s": 0.0})})
    with pytest.raises(InputError, match=r"vo.path: VO file .* overlap"):
        vo_stage(context(bad, gt), None)
    with pytest.raises(InputError, match="vo.path"):
        parse_scenario({"name": "t", "radio": {"base_stations": [{"name": "a", "position": [0, 0, 10]}]},
                        "vo": {"method": "file"}})


def test_camera_vo_result_to_body_increments():
    truth, gt = drive()
    Tbc = mount_transform(CameraMount())
    Tc = gt.T_world_body @ Tbc
    T_rel_cam = se3_inv(Tc[:-1]) @ Tc[1:]
    cov = np.tile(np.diag([1e-4, 1e-4, 4e-4, 1e-6, 1e-6, 1e-6]), (len(T_rel_cam), 1, 1))
    valid = np.ones(len(T_rel_cam), bool)
    valid[7] = False
    inc = vo_increments_from_camera(gt.t_s, T_rel_cam, cov, valid, Tbc)
    want = se3_inv(gt.T_world_body[:-1]) @ gt.T_world_body[1:]
    np.testing.assert_allclose(inc.T_rel[valid], want[valid], atol=1e-9)
    # camera z (forward) variance lands on body x, plus the lever arm (0.1 m up) times the
    # pitch-rate variance: the adjoint's [t]x R block
    assert inc.cov[0, 0, 0] == pytest.approx(4e-4 + 0.1 ** 2 * 1e-6, rel=1e-9)
    assert not inc.valid[7]


def test_vo_step_nees_is_six_for_a_calibrated_vo_and_scales_with_overconfidence():
    truth, gt = drive()
    vo = simulate_vo(np.random.default_rng(4), truth, gt.t_s)
    s = vo_step_nees(gt, vo)
    assert s["mean_lo"] * 0.9 <= 6.0 <= s["mean_hi"] * 1.1, s
    over = vo_step_nees(gt, scale_covariance(vo, 0.01))
    assert over["mean"] == pytest.approx(100 * s["mean"], rel=1e-9)


def test_schema_process_noise_mirrors_the_library_defaults():
    schema, lib = FusionProcessNoise().model_dump(), asdict(ProcessNoise())
    # set by the pipeline, not the user: the scale walk by VO source, the AoA-bias stds from the
    # measurements
    assert schema.pop("scale_std_per_sqrt_s") is None
    assert lib.pop("aoa_bias_std_rad") == () and lib.pop("toa_bias_std_m") == ()
    assert lib.pop("scale_std_per_sqrt_s") == SCALE_RW_BY_VO["clstm"]
    # the carrier offset's walk: in ppm in the schema, in Hz of the carrier in the library (the
    # pipeline converts it, with the state: None means no such state)
    assert lib.pop("cfo_std_hz_per_sqrt_s") is None
    ppm = schema.pop("cfo_std_ppm_per_sqrt_s")
    assert process_noise(FusionConfig(), "clstm", carrier_hz=28e9).cfo_std_hz_per_sqrt_s == \
        pytest.approx(ppm * 1e-6 * 28e9)
    assert schema == lib
    cfg = FusionConfig()
    for method in SCALE_RW_BY_VO:
        q = process_noise(cfg, method)
        assert q.scale_std_per_sqrt_s == SCALE_RW_BY_VO[method]
    assert process_noise(cfg, "clstm", np.full((2, 2), 0.01)).aoa_bias_std_rad == (0.01,) * 4
