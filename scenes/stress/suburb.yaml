# Stress: a sparse suburb. Low houses (4-10 m) on 80 m blocks, 16 m streets, two base stations
# at opposite corners: long ranges (up to ~450 m), low SNR, little redundancy.
name: stress-suburb
seed: 12
scene:
  kind: procedural
  blocks: [4, 3]
  block_size_m: [80, 80]
  street_width_m: 16
  building_height_m: [4, 10]
  lot_width_m: [12, 24]
  sidewalk_m: 3
  facade_materials: [brick, concrete]
  ground_material: concrete
  street_furniture: true
trajectory: {kind: drive, length_m: 600, speed_mps: 12, rate_hz: 10, height_m: 1.5}
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  tx_power_dbm: 30
  noise_figure_db: 7
  max_depth: 3
  rate_hz: 10
  base_stations:     # street centre lines at multiples of 96 m
    - {name: gnb-sw, position: [0, 0, 20], yaw_deg: 45, tilt_deg: 3, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-ne, position: [384, 288, 20], yaw_deg: -135, tilt_deg: 3, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa], min_std_toa_s: 1.0e-10, min_std_angle_rad: 0.0035}
vo: {method: emulated}
output: {dir: runs, plots: false}
