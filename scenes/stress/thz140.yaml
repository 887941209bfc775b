# Stress: sub-THz. 140 GHz, 2 GHz bandwidth, 16 x 16 arrays at the BS: pencil beams, high
# path loss, centimetre resolution; street furniture and glass left out (no ITU data for metal
# and glass at 140 GHz).
name: stress-140ghz
seed: 15
scene:
  kind: procedural
  blocks: [4, 3]
  block_size_m: [60, 60]
  street_width_m: 14
  building_height_m: [8, 40]
  lot_width_m: [12, 30]
  sidewalk_m: 3
  facade_materials: [concrete, brick]
  ground_material: concrete
  street_furniture: false
trajectory: {kind: drive, length_m: 400, speed_mps: 10, rate_hz: 10, height_m: 1.5}
radio:
  frequency_hz: 140.0e9
  bandwidth_hz: 2.0e9
  num_subcarriers: 2048
  tx_power_dbm: 30
  noise_figure_db: 10
  max_depth: 3
  rate_hz: 10
  base_stations:
    - {name: gnb-sw, position: [0, 0, 25], yaw_deg: 45, tilt_deg: 5, array: {rows: 16, cols: 16, pattern: tr38901}}
    - {name: gnb-se, position: [296, 0, 25], yaw_deg: 135, tilt_deg: 5, array: {rows: 16, cols: 16, pattern: tr38901}}
    - {name: gnb-ne, position: [296, 222, 25], yaw_deg: -135, tilt_deg: 5, array: {rows: 16, cols: 16, pattern: tr38901}}
    - {name: gnb-c, position: [148, 111, 30], yaw_deg: 90, tilt_deg: 10, array: {rows: 16, cols: 16, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa], min_std_toa_s: 1.0e-10, min_std_angle_rad: 0.0035}
vo: {method: emulated}
output: {dir: runs, plots: false}
