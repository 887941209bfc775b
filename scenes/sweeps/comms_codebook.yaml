# What does position-aided beam management buy? The flagship city (scenes/default.yaml) on an
# NR FR2 carrier (120 kHz subcarriers, 400 MHz channel), DFT codebooks oversampled 1, 2 and 4
# times per axis (52, 208, 812 beams per 8 x 8 array), one beam sweep per radio epoch (100 ms).
# Finer beams give more SNR but cost an exhaustive sweep more air time; the strategies that
# point from the fused or radio-only position sweep a few. Figures in docs/comms.md.
#   isac-sim sweep scenes/sweeps/comms_codebook.yaml --out runs/sweeps/comms-codebook
#   isac-sim report runs/sweeps/comms-codebook
name: comms-codebook
base: ../default.yaml
set:
  output.plots: false
  radio.numerology: {preset: fr2_120khz_400mhz}
  radio.bandwidth_hz: null
  radio.num_subcarriers: null
  comms.strategies: [exhaustive, fused, radio]
axes:
  comms.codebook.oversampling:
    labels: [1, 2, 4]
    values: [[1, 1], [2, 2], [4, 4]]
seeds: [7]
metrics: ["comms.*.mean_effective_se_bps_hz", "comms.*.training_overhead",
          "comms.*.median_snr_db", "comms.*.outage", "fused.p90_m"]
report:
  cdf: false
  plots:
    - {metric: comms.exhaustive.mean_effective_se_bps_hz, x: comms.codebook.oversampling}
    - {metric: comms.fused.mean_effective_se_bps_hz, x: comms.codebook.oversampling}
    - {metric: comms.radio.mean_effective_se_bps_hz, x: comms.codebook.oversampling}
