# Stress: a 2 km drive through an 8 x 5 block city whose three base stations stand in one
# corner: long stretches with NLOS links only, or none, far from the masts. VO carries the
# filter through; it must take the radio back without locking onto NLOS ghosts.
name: stress-long-nlos
seed: 14
scene:
  kind: procedural
  blocks: [8, 5]
  block_size_m: [60, 60]
  street_width_m: 14
  building_height_m: [10, 45]
  lot_width_m: [12, 30]
  sidewalk_m: 3
  facade_materials: [concrete, brick, glass]
  ground_material: concrete
  street_furniture: true
trajectory: {kind: drive, length_m: 2000, speed_mps: 12, rate_hz: 10, height_m: 1.5}
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  tx_power_dbm: 30
  noise_figure_db: 7
  max_depth: 3
  rate_hz: 10
  base_stations:     # street centre lines at multiples of 74 m
    - {name: gnb-a, position: [0, 0, 25], yaw_deg: 45, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-b, position: [148, 0, 25], yaw_deg: 90, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-c, position: [0, 148, 25], yaw_deg: 0, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa], min_std_toa_s: 1.0e-10, min_std_angle_rad: 0.0035}
vo: {method: emulated}
output: {dir: runs, plots: false}
