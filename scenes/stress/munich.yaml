# Stress: a Sionna bundled scene (munich) with a 175 m waypoint route up a wide street and two
# base stations (one on a 21 m roof, one on a 20 m pole): real building shapes, not a grid.
# The route was picked with at least 8 m clearance to the nearest building.
name: stress-munich
seed: 18
scene: {kind: sionna, name: munich}
trajectory:
  kind: waypoints
  waypoints: [[10.4, 27.4], [10.4, 67.4], [10.4, 107.4], [2.4, 127.4], [-1.6, 147.4], [6.4, 167.4], [10.4, 191.4]]
  speed_mps: 8
  rate_hz: 10
  height_m: 1.5
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  tx_power_dbm: 30
  noise_figure_db: 7
  max_depth: 3
  rate_hz: 10
  base_stations:
    - {name: gnb-roof, position: [35, 150, 25], yaw_deg: 180, tilt_deg: 10, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-pole, position: [-25, 50, 20], yaw_deg: 0, tilt_deg: 10, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa], min_std_toa_s: 1.0e-10, min_std_angle_rad: 0.0035}
vo: {method: emulated}
output: {dir: runs, plots: false}
