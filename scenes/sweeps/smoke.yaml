# A tiny sweep for tests and quick checks: 2 bandwidths x 2 transmit powers x 2 seeds over
# scenes/smoke.yaml (8 runs; a few minutes on 2 cores). Transmit power is not
# geometric, so each seed's city is traced, rendered and run through VO once and re-used by
# the other runs of that seed.
#   isac-sim sweep scenes/sweeps/smoke.yaml --out runs/sweeps/smoke --workers 2
#   isac-sim report runs/sweeps/smoke
name: smoke
base: ../smoke.yaml
set:
  output.plots: false
  radio.samples_per_src: 10000
axes:
  radio.bandwidth_hz: [100.0e6, 400.0e6]
  radio.tx_power_dbm: [0.0, 30.0]
seeds: 2
metrics: [radio.ate_rmse_m, radio.p90_m, radio.crlb_rmse_m, radio.availability]
