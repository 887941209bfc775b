# A tiny scenario for tests and quick checks: one block, two base stations, a few dozen epochs.
# Street centre lines at x, y = 0 and 52 (block 40 m + street 12 m).
name: smoke
seed: 1
scene:
  kind: procedural
  blocks: [1, 1]
  block_size_m: [40, 40]
  street_width_m: 12
  building_height_m: [8, 20]
  lot_width_m: [10, 20]
  street_furniture: false
trajectory:
  kind: drive
  length_m: 30
  speed_mps: 6
  rate_hz: 10
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  max_depth: 2
  rate_hz: 10
  base_stations:
    - {name: gnb-a, position: [0, 0, 15], yaw_deg: 45, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-b, position: [52, 52, 15], yaw_deg: -135, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement:
    model: geometric
    use: [toa, aoa]
    min_std_toa_s: 1.0e-10
    min_std_angle_rad: 0.0035
positioning:                     # one LOS link an epoch on this street, which integrity
  integrity: false               # monitoring never vouches for: plain least-squares fixes
camera:                          # a few dozen frames at the default size
  width: 640
  height: 192
  fov_deg: 90
  rate_hz: 10
  spp: 4
vo: {method: geometric_mono}     # VO on the rendered frames, fused with the radio (docs/fusion.md)
output:
  dir: runs
