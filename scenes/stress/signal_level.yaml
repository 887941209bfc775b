# Stress: the signal-level measurement model (OFDM pilots, DFT beam sweep, CFAR and ML delay /
# angle estimation on the synthesised channel, BS synchronisation and array phase errors) on
# the default city and route: measurements with a real estimator's outliers and threshold
# effect instead of "truth + Gaussian". VO emulated (the camera is not the point here).
name: stress-signal-level
seed: 19
scene:
  kind: procedural
  blocks: [4, 3]
  block_size_m: [60, 60]
  street_width_m: 14
  building_height_m: [8, 40]
  lot_width_m: [12, 30]
  sidewalk_m: 3
  facade_materials: [concrete, brick, glass]
  ground_material: concrete      # ITU concrete has data 1-330 GHz; asphalt only to 40 GHz
  street_furniture: true
trajectory:
  kind: drive
  length_m: 400
  speed_mps: 10
  rate_hz: 10
  max_accel_mps2: 2.0
  max_lat_accel_mps2: 3.0
  height_m: 1.5
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  tx_power_dbm: 30
  noise_figure_db: 7
  max_depth: 3
  rate_hz: 10
  ue_array: {rows: 1, cols: 1, pattern: iso}
  base_stations:
    - {name: gnb-sw, position: [0, 0, 25], yaw_deg: 45, tilt_deg: 5,
       array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}
    - {name: gnb-se, position: [296, 0, 25], yaw_deg: 135, tilt_deg: 5,
       array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}
    - {name: gnb-ne, position: [296, 222, 25], yaw_deg: -135, tilt_deg: 5,
       array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}
    - {name: gnb-c, position: [148, 111, 30], yaw_deg: 90, tilt_deg: 10,
       array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}
  measurement:
    model: signal
    use: [toa, aoa]
    min_std_toa_s: 1.0e-10       # 3 cm: synchronisation / hardware floor (reported std)
    min_std_angle_rad: 0.0035    # 0.2 deg: array calibration floor (reported std)
    signal:
      pilot_comb: 2              # PRS-like comb-2: 512 pilots, 1.28 us (384 m) delay window
      beam_oversampling: 2       # 16 x 16 DFT beams per 8 x 8 array
      sweep_taps: 4
      estimator: ml
      max_paths: 8
      false_alarm_prob: 1.0e-3
      bs_sync_error_std_s: 1.0e-10
      element_phase_error_std_rad: 0.2
vo: {method: emulated}
output: {dir: runs, plots: false}
