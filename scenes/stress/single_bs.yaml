# Stress: one base station (the default city's central mast). Every fix rests on one link, so
# no residual test can catch an NLOS link: integrity must say "no fix", fusion must not lock on.
name: stress-single-bs
seed: 13
scene:
  kind: procedural
  blocks: [4, 3]
  block_size_m: [60, 60]
  street_width_m: 14
  building_height_m: [8, 40]
  lot_width_m: [12, 30]
  sidewalk_m: 3
  facade_materials: [concrete, brick, glass]
  ground_material: concrete
  street_furniture: true
trajectory: {kind: drive, length_m: 400, speed_mps: 10, rate_hz: 10, height_m: 1.5}
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  tx_power_dbm: 30
  noise_figure_db: 7
  max_depth: 3
  rate_hz: 10
  base_stations:
    - {name: gnb-c, position: [148, 111, 30], yaw_deg: 90, tilt_deg: 10, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa], min_std_toa_s: 1.0e-10, min_std_angle_rad: 0.0035}
vo: {method: emulated}
output: {dir: runs, plots: false}
