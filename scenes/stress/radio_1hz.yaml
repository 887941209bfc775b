# Stress: radio at 1 Hz (a positioning reference signal every second) under 10 Hz VO: ten VO
# steps between updates, so a wrong update is not corrected for a second.
name: stress-radio-1hz
seed: 16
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
  rate_hz: 1
  base_stations:
    - {name: gnb-sw, position: [0, 0, 25], yaw_deg: 45, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-se, position: [296, 0, 25], yaw_deg: 135, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-ne, position: [296, 222, 25], yaw_deg: -135, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-c, position: [148, 111, 30], yaw_deg: 90, tilt_deg: 10, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa], min_std_toa_s: 1.0e-10, min_std_angle_rad: 0.0035}
vo: {method: emulated}
output: {dir: runs, plots: false}
