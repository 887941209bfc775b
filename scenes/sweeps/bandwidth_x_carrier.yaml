# Radio-only localization accuracy against bandwidth and carrier, over the flagship city
# (scenes/default.yaml): 3 carriers x 4 bandwidths x 10 drops (seeds: each seed is another
# city and another drive). Every carrier is traced once per seed; bandwidth is not geometric,
# so its 4 values re-use that trace (cache in <out>/cache).
#   isac-sim sweep scenes/sweeps/bandwidth_x_carrier.yaml --out runs/sweeps/bw-carrier
#   isac-sim report runs/sweeps/bw-carrier
# Expect ATE to fall roughly as 1/bandwidth until the angle and NLOS terms dominate, and the
# PEB (radio.crlb_rmse_m) to track it.
name: bandwidth-x-carrier
base: ../default.yaml
set:
  output.plots: false            # per-run plots; the sweep report draws its own
axes:
  radio.frequency_hz: [28.0e+9, 73.0e+9, 140.0e+9]
  radio.bandwidth_hz: {logspace: [100.0e+6, 1.6e+9], num: 4}   # 100, 252, 635, 1600 MHz
seeds: 10
metrics: [radio.ate_rmse_m, radio.p90_m, radio.crlb_rmse_m, radio.availability, radio.los_share]
report:
  plots:
    - {metric: radio.ate_rmse_m, x: radio.bandwidth_hz, hue: radio.frequency_hz}
    - {metric: radio.crlb_rmse_m, x: radio.bandwidth_hz, hue: radio.frequency_hz}
    - {metric: radio.p90_m, x: radio.bandwidth_hz, hue: radio.frequency_hz, stat: median}
