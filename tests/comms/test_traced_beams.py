"""Beams on real Sionna traces of a tiny procedural world (no mocks): the steering convention
against Sionna's own per-element coefficients, and position-aided = exhaustive on pure LOS."""

import numpy as np
import pytest

from isac_sim.comms.beams import candidate_beams
from isac_sim.comms.channel import beam_gains, subcarrier_offsets_hz
from isac_sim.comms.codebook import dft_codebook, element_coords, steering
from isac_sim.geometry import Trajectory, pose_from_xyz_yaw
from isac_sim.radio.models import unit_vector
from isac_sim.radio.trace import (_orientation, _planar_array, bs_rotation, load_radio_scene,
                                  resolve_materials, trace)
from isac_sim.scenario import ArrayConfig, BaseStation, ProceduralScene, RadioConfig
from isac_sim.world import build_world

BS_POS = (0.0, 0.0, 10.0)
UE = np.array([[3.0, 20.0, 1.5], [-3.0, 30.0, 1.5], [2.5, 40.0, 1.5], [-4.0, 12.0, 1.5]])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    cfg = ProceduralScene(blocks=(1, 1), block_size_m=(40, 40), street_width_m=12,
                          building_height_m=(8, 12), lot_width_m=(10, 20), street_furniture=False)
    return build_world(cfg, seed=3, cache_dir=tmp_path_factory.mktemp("cache"))


def _radio(max_depth, rows=4, cols=6):
    bs = BaseStation(name="a", position=BS_POS, yaw_deg=80.0, tilt_deg=10.0,
                     array=ArrayConfig(rows=rows, cols=cols, pattern="tr38901"))
    return RadioConfig(base_stations=[bs], max_depth=max_depth, samples_per_src=20_000)


def _ue():
    return Trajectory(np.arange(len(UE)) * 0.1, pose_from_xyz_yaw(UE, np.full(len(UE), 0.3)))


def test_steering_matches_sionnas_per_element_coefficients(world):
    """Our element order and phase sign against Sionna's synthetic array on every traced path."""
    from sionna.rt import PathSolver, Receiver, Transmitter

    radio = _radio(max_depth=1)
    bs = radio.base_stations[0]
    scene = load_radio_scene(world, resolve_materials(world.radio_materials(), radio.frequency_hz, {}),
                             radio.frequency_hz)
    scene.tx_array = _planar_array(bs.array)
    scene.rx_array = _planar_array(radio.ue_array)
    R = bs_rotation(bs)
    scene.add(Transmitter("bs", position=list(BS_POS), orientation=list(_orientation(R))))
    scene.add(Receiver("ue", position=[float(v) for v in UE[0]]))
    paths = PathSolver()(scene, max_depth=1, samples_per_src=20_000, synthetic_array=True)
    a = paths.a[0].numpy() + 1j * paths.a[1].numpy()            # [rx, rx_ant, tx, tx_ant, p]
    valid = paths.valid.numpy()[0, 0].astype(bool)
    a = a[0, 0, 0][:, valid]                                     # (M, P)
    k = unit_vector(paths.theta_t.numpy()[0, 0][valid], paths.phi_t.numpy()[0, 0][valid])
    ours = steering(element_coords(4, 6, 0.5), k @ R)           # (P, M)
    assert a.shape[1] >= 2                                        # LOS and a ground bounce
    np.testing.assert_allclose(a / a[:1], ours.T / ours.T[:1], atol=1e-4)


def test_position_aided_beam_equals_the_sweep_on_free_space_los(world, tmp_path):
    """Only the direct path (max_depth 0) and a zero position error: the beam towards the true
    position is the exhaustive sweep's best beam, at every epoch."""
    radio = _radio(max_depth=0, rows=8, cols=8)
    table, _ = trace(world, radio, _ue(), cache_dir=tmp_path, progress=False)
    df = table.paths
    assert df.los.all() and len(df) == len(UE)
    cb = dft_codebook(8, 8, 0.5)
    coords = element_coords(8, 8, 0.5)
    f = subcarrier_offsets_hz(1024, 390625.0, 32)
    R = table.bs_rot[0]
    for e in range(len(UE)):
        p = df[df.epoch == e]
        g = beam_gains((p.gain_re + 1j * p.gain_im).to_numpy(), p.tau_s.to_numpy(),
                       unit_vector(p.theta_t.to_numpy(), p.phi_t.to_numpy()) @ R,
                       unit_vector(p.theta_r.to_numpy(), p.phi_r.to_numpy()) @ table.ue_rot[e],
                       coords, np.zeros((1, 2)), cb.weights, f)
        best = int(np.argmax(g.mean(0)))
        cand = candidate_beams(table.ue_pos_m[e], np.zeros((3, 3)), table.bs_pos_m[0], R,
                               coords, cb, 0.95, 7)
        assert list(cand) == [best], e
