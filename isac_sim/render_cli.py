"""``isac-sim render SCENARIO.yaml --out DIR``: camera frames in KITTI odometry layout."""

from __future__ import annotations

from .scenario import CameraConfig, load_scenario


def _cmd_render(args) -> int:
    from .camera.kitti import export_sequence  # deferred: scipy.spatial (CLI start-up)
    from .pipeline.camera import render_scenario  # deferred: fusion's scipy.stats (CLI start-up)

    scn = load_scenario(args.scenario, args.set)
    log = (lambda *a, **k: None) if args.quiet else print
    if scn.camera is None:
        log(f"{args.scenario}: no camera section, rendering with the defaults")
        scn = scn.model_copy(update={"camera": CameraConfig()})
    seq = render_scenario(scn, progress=not args.quiet, log=log)
    out = export_sequence(seq.folder, args.out)
    how = "cache hit" if seq.cache_hit else f"rendered in {seq.info.get('render_s', 0):.1f} s"
    cam = seq.camera
    print(f"{len(seq)} frames {cam.width}x{cam.height}{' stereo' if seq.stereo else ''} "
          f"({how}) -> {out}")
    return 0


def register(sub) -> None:
    """Add the ``render`` subcommand to the CLI's subparsers."""
    r = sub.add_parser("render", help="render the camera frames of a scenario (KITTI layout)")
    r.add_argument("scenario")
    r.add_argument("--out", required=True, help="folder to write image_2/, calib.txt, ... into")
    r.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="dotted override, e.g. camera.stereo_baseline_m=0.54 (repeatable)")
    r.add_argument("--quiet", action="store_true", help="no progress bar or log lines")
    r.set_defaults(fn=_cmd_render)
