# Sensing and communication against bandwidth and the number of base stations: the flagship
# city with traffic (scenes/isac_sensing.yaml), every base station a monostatic radar, 100 vs
# 400 MHz (1024 subcarriers: 0.375 vs 1.5 m range bins), 2 vs 4 base stations; tracking OSPA,
# detection probability and the beam strategies' rate. One drop (add seeds for confidence
# intervals; each seed is a new city and traffic). The camera is replaced by the VO emulator
# here (its frames do not depend on the radio). Figures in docs/sensing.md.
#   isac-sim sweep scenes/sweeps/isac_bandwidth_bs.yaml --out runs/sweeps/isac-bw-bs
#   isac-sim report runs/sweeps/isac-bw-bs
name: isac-bandwidth-bs
base: ../isac_sensing.yaml
set:
  output.plots: false
  camera: null
  vo: {method: emulated}
  sensing.base_stations: null
  sensing.rate_hz: 1
axes:
  radio.bandwidth_hz: [100.0e6, 400.0e6]
  radio.base_stations:
    labels: [2, 4]
    values:
      - [{name: gnb-sw, position: [0, 0, 25], yaw_deg: 45, tilt_deg: 5,
          array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}},
         {name: gnb-c, position: [148, 111, 30], yaw_deg: 90, tilt_deg: 10,
          array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}]
      - [{name: gnb-sw, position: [0, 0, 25], yaw_deg: 45, tilt_deg: 5,
          array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}},
         {name: gnb-se, position: [296, 0, 25], yaw_deg: 135, tilt_deg: 5,
          array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}},
         {name: gnb-ne, position: [296, 222, 25], yaw_deg: -135, tilt_deg: 5,
          array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}},
         {name: gnb-c, position: [148, 111, 30], yaw_deg: 90, tilt_deg: 10,
          array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}]
seeds: [7]
metrics: ["sensing.ospa_mean_m", "sensing.ospa_all_mean_m", "sensing.detection_probability",
          "sensing.false_alarm_rate", "sensing.range_rmse_m", "comms.*.mean_effective_se_bps_hz",
          "fused.p90_m"]
report:
  cdf: false
  plots:
    - {metric: sensing.ospa_all_mean_m, x: radio.bandwidth_hz, hue: radio.base_stations}
    - {metric: sensing.detection_probability, x: radio.bandwidth_hz, hue: radio.base_stations}
    - {metric: comms.fused.mean_effective_se_bps_hz, x: radio.bandwidth_hz, hue: radio.base_stations}
