# How many base stations does camera + radio fusion need, and does the VO method matter?
# 1 to 4 base stations of the flagship city (scenes/default.yaml) x two VO methods x 5 drops.
# The base-station axis takes whole lists (labels say how many); the VO method is not
# geometric, so each (seed, base-station set) is traced and rendered once.
#   isac-sim sweep scenes/sweeps/base_stations_x_vo.yaml --out runs/sweeps/bs-vo
#   isac-sim report runs/sweeps/bs-vo
name: base-stations-x-vo
base: ../default.yaml
set:
  output.plots: false
axes:
  radio.base_stations:
    labels: [1, 2, 3, 4]
    values:
      - [&sw {name: gnb-sw, position: [0, 0, 25], yaw_deg: 45, tilt_deg: 5,
              array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}]
      - [*sw, &ne {name: gnb-ne, position: [296, 222, 25], yaw_deg: -135, tilt_deg: 5,
                   array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}]
      - [*sw, *ne, &se {name: gnb-se, position: [296, 0, 25], yaw_deg: 135, tilt_deg: 5,
                        array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}]
      - [*sw, *ne, *se, {name: gnb-c, position: [148, 111, 30], yaw_deg: 90, tilt_deg: 10,
                         array: {rows: 8, cols: 8, spacing_wavelengths: 0.5, pattern: tr38901}}]
  vo.method: [geometric_mono, clstm]
seeds: 5
metrics: ["*.ate_rmse_m", "*.p90_m", "*.availability", "*.t_rel_pct"]
report:
  plots:
    - {metric: radio.ate_rmse_m, x: radio.base_stations, hue: vo.method}
