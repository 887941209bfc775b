# Stress: a dense high-rise canyon. 40-100 m towers on 50 m blocks with 10 m streets, base
# stations below the roof line: most links are NLOS, the few LOS ones short-lived.
# Failure mode: NLOS first paths everywhere, few redundant LOS links (docs/robustness.md).
name: stress-canyon
seed: 11
scene:
  kind: procedural
  blocks: [4, 3]
  block_size_m: [50, 50]
  street_width_m: 10
  building_height_m: [40, 100]
  lot_width_m: [10, 25]
  sidewalk_m: 2
  facade_materials: [concrete, glass]
  ground_material: concrete
  street_furniture: true
trajectory: {kind: drive, length_m: 400, speed_mps: 10, rate_hz: 10, height_m: 1.5, lane_offset_m: 2.5, turn_radius_m: 5}
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  tx_power_dbm: 30
  noise_figure_db: 7
  max_depth: 3
  rate_hz: 10
  base_stations:     # street centre lines at multiples of 60 m
    - {name: gnb-a, position: [0, 0, 20], yaw_deg: 45, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-b, position: [240, 0, 20], yaw_deg: 135, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-c, position: [240, 180, 20], yaw_deg: -135, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-d, position: [0, 180, 20], yaw_deg: -45, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa], min_std_toa_s: 1.0e-10, min_std_angle_rad: 0.0035}
vo: {method: emulated}
output: {dir: runs, plots: false}
