# Bring your own data (docs/byo_data.md): your route as KITTI odometry ground truth (camera poses,
# as KITTI ships them), your VO result in KITTI format, simulated 28 GHz radio along the route.
# gt_camera.kitti and vo_camera.kitti are made by make_data.py (a 40 s, 290 m L-shaped drive).
# Street centre lines of this 2 x 2 block city: x, y = 0, 74, 148 [m].
name: byo-kitti
seed: 3
scene: {kind: procedural, blocks: [2, 2], block_size_m: [60, 60], street_width_m: 14,
        building_height_m: [10, 35], street_furniture: false}
trajectory:
  kind: file
  path: gt_camera.kitti          # relative to this file
  format: kitti
  rate_hz: 10                    # KITTI files carry no time stamps
  frame: camera                  # camera poses, OpenCV axes (x right, y down, z forward)
  origin_m: [0, 10]              # the first pose: on the street x = 0, 10 m north of the crossing
  yaw_deg: 90                    # heading north (+y)
  height_m: 1.5                  # UE (body origin) above the ground; the camera is camera.mount above it
radio:
  frequency_hz: 28.0e9
  bandwidth_hz: 400.0e6
  num_subcarriers: 1024
  max_depth: 2
  rate_hz: 2                     # radio epochs per second (the trace is the slow part)
  base_stations:
    - {name: gnb-sw, position: [7, 7, 25], yaw_deg: 45, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-se, position: [141, 7, 25], yaw_deg: 135, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-nw, position: [7, 141, 25], yaw_deg: -45, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
    - {name: gnb-ne, position: [141, 141, 25], yaw_deg: -135, tilt_deg: 5, array: {rows: 8, cols: 8, pattern: tr38901}}
  measurement: {model: geometric, use: [toa, aoa]}
vo:
  method: file
  path: vo_camera.kitti          # your VO output, KITTI format, frame k at k / rate_hz
  format: kitti
  rate_hz: 10
  frame: camera                  # camera poses, mounted as camera.mount (default: level, 0.1 m up)
fusion: {mode: tight, use: [toa, aoa], smoother: rts}
output:
  dir: runs
