"""The checked cache (isac_sim.cache): corrupt entries of every kind are recomputed to the same
content, killed runs' temporary folders are removed, and ``isac-sim cache info|clean``.

Real data throughout: a tiny procedural world, a real Sionna trace, real Mitsuba frames, real
processes killed with SIGKILL; the end-to-end test runs the smoke scenario.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from isac_sim import cache
from isac_sim.cli import main
from isac_sim.geometry import Trajectory, pose_from_xyz_yaw
from isac_sim.pipeline import run_scenario, stage_rng
from isac_sim.radio.trace import PATHS_FILE, trace
from isac_sim.scenario import (ArrayConfig, BaseStation, ProceduralScene, RadioConfig,
                               load_scenario, parse_scenario)
from isac_sim.trajectory import make_trajectory
from isac_sim.world import build_world

ROOT = Path(__file__).resolve().parents[1]
TINY_CITY = ProceduralScene(blocks=(1, 1), block_size_m=(40, 40), street_width_m=12,
                            building_height_m=(8, 12), lot_width_m=(10, 20),
                            street_furniture=False)


def corrupt(path: Path, how: str) -> None:
    """Damage one file as a full disk or a killed copy would: ``truncate`` it to half, or
    overwrite it with ``garbage`` of the same size (only the content hash can tell)."""
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif how == "garbage":
        path.write_bytes(np.random.default_rng(0).integers(0, 256, len(data), np.uint8).tobytes())
    else:
        raise ValueError(how)


def files_of(folder: Path) -> dict[str, bytes]:
    """Every file of an entry but its manifest (whose ``created`` stamp differs), by content."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != cache.MANIFEST}


def dead_pid() -> int:
    """The pid of a process that has just exited (not reused in the next instants)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def tmp_names(kind_dir: Path) -> list[str]:
    return sorted(p.name for p in kind_dir.iterdir() if p.name.startswith(cache.TMP_PREFIX))


class Lines(list):
    """A ``log`` callable that keeps the lines."""

    def __call__(self, *parts):
        self.append(" ".join(str(p) for p in parts))


# ----------------------------------------------------------------------------- any kind
def _write_three(tmp: Path) -> None:
    (tmp / "sub").mkdir()
    (tmp / "sub" / "a.bin").write_bytes(bytes(range(256)) * 40)
    (tmp / "b.txt").write_text("hello\n")
    (tmp / "c.npz").write_bytes(b"\x00" * 10)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "missing file", "no manifest",
                                    "bad manifest", "empty file"])
def test_damaged_entry_is_logged_once_and_remade(tmp_path, damage):
    calls = []

    def write(tmp):
        calls.append(tmp)
        _write_three(tmp)

    folder, hit = cache.entry(tmp_path, "vo", "k1", write)
    assert not hit and cache.verify(folder, kind="vo", key="k1") is None
    good = files_of(folder)
    man = json.loads((folder / cache.MANIFEST).read_text())
    assert set(man["files"]) == set(good) and man["kind"] == "vo" and man["key"] == "k1"
    assert man["files"]["b.txt"]["size"] == 6
    assert cache.entry(tmp_path, "vo", "k1", write) == (folder, True) and len(calls) == 1

    target = folder / "sub" / "a.bin"
    if damage in ("truncate", "garbage"):
        corrupt(target, damage)
    elif damage == "missing file":
        target.unlink()
    elif damage == "no manifest":  # also what an entry of an older isac-sim looks like
        (folder / cache.MANIFEST).unlink()
    elif damage == "bad manifest":
        (folder / cache.MANIFEST).write_text('{"format": 1, "files": ')
    else:
        target.write_bytes(b"")
    lines = Lines()
    again, hit = cache.entry(tmp_path, "vo", "k1", write, log=lines)
    assert (again, hit) == (folder, False) and len(calls) == 2
    assert len(lines) == 1 and "vo entry k1 is corrupt" in lines[0] and "recomputing" in lines[0]
    assert files_of(folder) == good
    assert tmp_names(tmp_path / "vo") == []


def test_default_log_is_one_warning(tmp_path, caplog):
    folder, _ = cache.entry(tmp_path, "traces", "k", _write_three)
    corrupt(folder / "b.txt", "garbage")
    with caplog.at_level(logging.WARNING, logger="isac_sim.cache"):
        cache.entry(tmp_path, "traces", "k", _write_three)
    assert [r.getMessage() for r in caplog.records] == [
        "cache: traces entry k is corrupt (b.txt changed: content hash); recomputing it"]


def test_failed_writer_leaves_nothing(tmp_path):
    with pytest.raises(ZeroDivisionError):
        cache.entry(tmp_path, "frames", "k", lambda tmp: 1 / 0)
    assert list((tmp_path / "frames").iterdir()) == []


def test_concurrent_repair_of_one_corrupt_entry(tmp_path):
    """Eight threads find the same corrupt entry: each gets a whole one, none is left broken."""
    folder, _ = cache.entry(tmp_path, "frames", "k", _write_three)
    good = files_of(folder)
    corrupt(folder / "sub" / "a.bin", "truncate")
    out = []

    def use():
        f, _ = cache.entry(tmp_path, "frames", "k", _write_three, log=lambda s: None)
        out.append(files_of(f))

    threads = [threading.Thread(target=use) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 8 and all(o == good for o in out)
    assert cache.verify(folder, kind="frames", key="k") is None
    assert tmp_names(tmp_path / "frames") == []


def test_unknown_kind_and_bad_key(tmp_path):
    with pytest.raises(ValueError, match="unknown cache kind"):
        cache.entry(tmp_path, "meshes", "k", _write_three)
    with pytest.raises(ValueError, match="bad cache key"):
        cache.entry(tmp_path, "vo", "../k", _write_three)


# ----------------------------------------------------------------------------- killed runs
_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from isac_sim import cache

    def write(tmp):
        (tmp / "image_2").mkdir()
        (tmp / "image_2" / "000000.png").write_bytes(b"half a frame")
        Path(sys.argv[2]).write_text("writing")
        time.sleep(600)

    cache.entry(sys.argv[1], "frames", "k", write)
""")


def test_killed_run_tmp_folder_is_removed_by_the_next_run(tmp_path):
    ready = tmp_path / "ready"
    p = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(tmp_path), str(ready)],
                         cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        deadline = time.time() + 120
        while not ready.exists():
            assert p.poll() is None, "the writer died early"
            assert time.time() < deadline, "the writer never started"
            time.sleep(0.1)
        # a live writer's folder is never touched
        cache.entry(tmp_path, "frames", "other", _write_three)
        left = tmp_names(tmp_path / "frames")
        assert len(left) == 1 and f"-{p.pid}-" in left[0]
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    assert tmp_names(tmp_path / "frames") == left  # the kill left its temporary folder
    lines = Lines()
    folder, hit = cache.entry(tmp_path, "frames", "k", _write_three, log=lines)
    assert not hit and cache.verify(folder) is None
    assert tmp_names(tmp_path / "frames") == []
    assert len(lines) == 1 and "removed 1 temporary folder" in lines[0]


def test_stale_rules_pid_host_and_age(tmp_path):
    kind_dir = tmp_path / "traces"
    kind_dir.mkdir()
    host = cache._HOST
    other = "000000" if host != "000000" else "111111"
    dead = dead_pid()
    names = {
        "dead here": f".tmp-a-{dead}-0123abcd-{host}",
        "dead, older isac-sim name": f".tmp-b-{dead}-0123abcd",
        "alive (this process)": f".tmp-c-{os.getpid()}-0123abcd-{host}",
        "other host, fresh": f".tmp-d-{dead}-0123abcd-{other}",
        "other host, two days old": f".tmp-e-{dead}-0123abcd-{other}",
        "older trace temp file, two days old": "tmpabc123.tmp",
    }
    for what, n in names.items():
        p = kind_dir / n
        if n.endswith(".tmp"):
            p.write_bytes(b"x")
        else:
            p.mkdir()
            (p / "f").write_bytes(b"x")
        if "two days old" in what:
            old = time.time() - 2 * 86400
            for q in (p / "f", p) if p.is_dir() else (p,):
                os.utime(q, (old, old))
    gone = {p.name for p in cache.remove_stale(kind_dir)}
    kept = {p.name for p in kind_dir.iterdir()}
    assert gone == {names[w] for w in ("dead here", "dead, older isac-sim name",
                                       "other host, two days old",
                                       "older trace temp file, two days old")}
    assert kept == {names["alive (this process)"], names["other host, fresh"]}


# ----------------------------------------------------------------------------- worlds
@pytest.mark.parametrize("how", ["truncate", "garbage"])
def test_world_entry_recomputed(tmp_path, how):
    w = build_world(TINY_CITY, seed=3, cache_dir=tmp_path)
    folder = w.xml_path.parent
    good = files_of(folder)
    mesh = w.surfaces[0].mesh_path
    corrupt(mesh, how)
    corrupt(w.xml_path, how)
    lines = Lines()
    w2 = build_world(TINY_CITY, seed=3, cache_dir=tmp_path, log=lines)
    assert len(lines) == 1 and f"worlds entry {w.digest} is corrupt" in lines[0]
    assert files_of(folder) == good
    assert w2.digest == w.digest and w2.xml_path == w.xml_path
    assert [s.mesh_path for s in w2.surfaces] == [s.mesh_path for s in w.surfaces]
    # an entry without a manifest (written by an older isac-sim) is remade too
    (folder / cache.MANIFEST).unlink()
    build_world(TINY_CITY, seed=3, cache_dir=tmp_path, log=lines)
    assert len(lines) == 2 and "no manifest" in lines[1] and files_of(folder) == good


# ----------------------------------------------------------------------------- traces
@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    return build_world(TINY_CITY, seed=3, cache_dir=tmp_path_factory.mktemp("world"))


def _radio():
    bs = BaseStation(name="a", position=(0.0, 0.0, 10.0), yaw_deg=80.0, tilt_deg=10.0,
                     array=ArrayConfig(rows=4, cols=4, pattern="iso"))
    return RadioConfig(base_stations=[bs], max_depth=1, samples_per_src=20_000)


def _ue():
    xyz = np.array([[3.0, 20.0, 1.5], [-3.0, 30.0, 1.5], [2.5, 40.0, 1.5]])
    return Trajectory(np.arange(3) * 0.1, pose_from_xyz_yaw(xyz, np.full(3, 0.3)))


@pytest.mark.parametrize("how", ["truncate", "garbage"])
def test_trace_entry_recomputed(tiny_world, tmp_path, how):
    t1, s1 = trace(tiny_world, _radio(), _ue(), cache_dir=tmp_path, progress=False)
    path = tmp_path / "traces" / s1["key"] / PATHS_FILE
    assert not s1["cache_hit"] and path.is_file() and len(t1.paths) > 0
    corrupt(path, how)
    lines = Lines()
    t2, s2 = trace(tiny_world, _radio(), _ue(), cache_dir=tmp_path, progress=False, log=lines)
    assert not s2["cache_hit"] and s2["solver_calls"] > 0
    assert len(lines) == 1 and f"traces entry {s1['key']} is corrupt" in lines[0]
    pd.testing.assert_frame_equal(t2.paths, t1.paths)
    t3, s3 = trace(tiny_world, _radio(), _ue(), cache_dir=tmp_path, progress=False, log=lines)
    assert s3["cache_hit"] and s3["solver_calls"] == 0 and len(lines) == 1
    pd.testing.assert_frame_equal(t3.paths, t1.paths)


def test_old_trace_file_is_replaced(tiny_world, tmp_path):
    """A trace cached by an older isac-sim (``traces/<key>.parquet``, no manifest) is traced
    again into a checked entry, and the old file removed."""
    t1, s1 = trace(tiny_world, _radio(), _ue(), cache_dir=tmp_path, progress=False)
    old = tmp_path / "traces" / f"{s1['key']}.parquet"
    (tmp_path / "traces" / s1["key"] / PATHS_FILE).rename(old)
    cache._discard(tmp_path / "traces" / s1["key"])
    t2, s2 = trace(tiny_world, _radio(), _ue(), cache_dir=tmp_path, progress=False)
    assert not s2["cache_hit"] and not old.exists()
    pd.testing.assert_frame_equal(t2.paths, t1.paths)


# ----------------------------------------------------------------------------- frames
def _camera_scenario():
    d = yaml.safe_load((ROOT / "scenes" / "smoke.yaml").read_text())
    d["trajectory"]["length_m"] = 8.0
    d["camera"] = {"width": 64, "height": 32, "spp": 1, "integrator": "albedo", "depth": True}
    return parse_scenario(d)


@pytest.fixture(scope="module")
def camera_setup(tmp_path_factory):
    from isac_sim.camera.render import render_sequence

    scn = _camera_scenario()
    world = build_world(scn.scene, seed=scn.seed, cache_dir=tmp_path_factory.mktemp("world"))
    gt = make_trajectory(scn.trajectory, world, stage_rng(scn.seed, "trajectory"))

    def render(cache_dir, **kw):
        return render_sequence(world, gt, scn.camera, cache_dir=cache_dir, texture_seed=1,
                               rng=stage_rng(scn.seed, "camera"), frames=np.array([0, 2, 4]),
                               progress=False, **kw)

    return render


@pytest.mark.parametrize("how", ["truncate", "garbage"])
def test_frame_entry_recomputed(camera_setup, tmp_path, how):
    render = camera_setup
    a = render(tmp_path)
    good = files_of(a.folder)
    assert not a.cache_hit and len(a) == 3
    corrupt(a.image_path(1), how)
    corrupt(a.folder / "depth_2" / "000002.png", how)
    # a preview that only takes whole entries does not take this one
    assert render(tmp_path, only_cached=True) is None
    lines = Lines()
    b = render(tmp_path, log=lines)
    assert not b.cache_hit and b.key == a.key and b.folder == a.folder
    assert sum("is corrupt" in s for s in lines) == 1 and f"frames entry {a.key}" in lines[0]
    for k in range(len(b)):
        assert b.image(k).shape == (32, 64, 3)
    assert files_of(b.folder) == {k: v for k, v in good.items() if k != "sequence.json"} | {
        "sequence.json": (b.folder / "sequence.json").read_bytes()}  # timings differ there
    c = render(tmp_path, log=lines, only_cached=True)
    assert c.cache_hit and files_of(c.folder) == files_of(b.folder)


def test_frame_folder_check_is_fast(tmp_path):
    """555 frames of 640x192 (~130 kB PNGs, ~72 MB): checking the whole entry takes well under
    a second (about 0.2 s on a 2-core VM)."""
    rng = np.random.default_rng(0)
    blob = rng.integers(0, 256, 130_000, np.uint8).tobytes()

    def write(tmp):
        (tmp / "image_2").mkdir()
        for k in range(555):
            (tmp / "image_2" / f"{k:06d}.png").write_bytes(blob[k:] + blob[:k])

    folder, _ = cache.entry(tmp_path, "frames", "big", write)
    t0 = time.perf_counter()
    assert cache.verify(folder, kind="frames", key="big") is None
    assert time.perf_counter() - t0 < 2.0


# ----------------------------------------------------------------------------- CLI
def _fill(cache_dir: Path) -> None:
    for kind in cache.KINDS:
        cache.entry(cache_dir, kind, f"{kind}-key", _write_three)


def test_cli_info_and_clean(tmp_path, capsys):
    d = tmp_path / "c"
    _fill(d)
    (d / "frames" / f".tmp-x-{dead_pid()}-0123abcd").mkdir()
    corrupt(d / "vo" / "vo-key" / "b.txt", "garbage")
    assert main(["cache", "info", "--cache-dir", str(d)]) == 0
    out = capsys.readouterr().out
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines()[2:]}
    assert out.splitlines()[0] == f"cache {d}"
    size = sum(f.stat().st_size for f in (d / "frames").rglob("*") if f.is_file()
               and f.name != ".lock")
    assert rows["frames"] == ["frames", "1", f"{size / 1e3:.1f}", "kB", "0", "1", "(1", "stale)"]
    assert rows["worlds"][1] == "1" and rows["vo"][4] == "0"  # sizes only: the hash is not read
    assert rows["total"][1] == "4"
    assert main(["cache", "info", "--check", "--json", "--cache-dir", str(d)]) == 0
    info = json.loads(capsys.readouterr().out)["kinds"]
    assert info["vo"]["invalid"] == 1 and info["traces"]["invalid"] == 0
    assert info["frames"]["stale_tmp"] == 1

    # clean by kind (aliases accepted), then by age
    assert main(["cache", "clean", "--kind", "frame", "--kind", "vo", "--cache-dir", str(d)]) == 0
    assert "removed 2 entries" in capsys.readouterr().out
    assert [p.name for p in (d / "frames").iterdir() if p.name != ".lock"] == []
    assert not (d / "vo" / "vo-key").exists() and (d / "traces" / "traces-key").is_dir()
    old = time.time() - 3 * 86400
    os.utime(d / "worlds" / "worlds-key" / cache.MANIFEST, (old, old))
    assert main(["cache", "clean", "--older-than", "2", "--dry-run", "--cache-dir", str(d)]) == 0
    assert "would remove 1 entry" in capsys.readouterr().out
    assert (d / "worlds" / "worlds-key").is_dir()
    assert main(["cache", "clean", "--older-than", "2", "--cache-dir", str(d)]) == 0
    assert "removed 1 entry" in capsys.readouterr().out
    assert not (d / "worlds" / "worlds-key").exists() and (d / "traces" / "traces-key").is_dir()
    # a hit marks the entry used: it survives an age cleaning
    os.utime(d / "traces" / "traces-key" / cache.MANIFEST, (old, old))
    assert cache.entry(d, "traces", "traces-key", _write_three)[1]
    assert main(["cache", "clean", "--older-than", "2", "--cache-dir", str(d)]) == 0
    assert (d / "traces" / "traces-key").is_dir()


def test_cli_cache_dir_from_the_scenario(tmp_path, capsys):
    d = tmp_path / "from-scenario"
    _fill(d)
    assert main(["cache", "info", str(ROOT / "scenes" / "smoke.yaml"),
                 "--set", f"output.cache_dir={d}"]) == 0
    assert f"cache {d}" in capsys.readouterr().out
    assert main(["cache", "info", "--cache-dir", str(tmp_path / "none")]) == 0
    assert "no cache there yet" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["cache", "info"],                                            # no folder given
    ["cache", "clean", "--kind", "meshes", "--cache-dir", "x"],   # unknown kind
    ["cache", "clean", "--older-than", "-1", "--cache-dir", "x"],  # negative age
    ["cache", "clean", "--older-than", "soon", "--cache-dir", "x"],
    ["cache"],                                                     # no sub-command
])
def test_cli_bad_input_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        code = main(argv)
        raise SystemExit(code)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]


# ----------------------------------------------------------------------------- end to end
def test_smoke_run_recomputes_every_corrupt_kind_to_the_same_metrics(tmp_path, caplog):
    """Acceptance (issue 14): run the smoke scenario; truncate the trace parquet, overwrite one
    frame PNG with garbage, truncate the VO result and a world mesh, leave a killed run's
    temporary folder; the next run recomputes each (one line each) and writes the same
    metrics.json, byte for byte."""
    c = tmp_path / "cache"
    scn = load_scenario(str(ROOT / "scenes" / "smoke.yaml"),
                        [f"output.dir={tmp_path}", f"output.cache_dir={c}"])
    a = run_scenario(scn, out=tmp_path / "a", progress=False, log=lambda *x: None)

    def only(kind):
        (entry,) = [p for p in (c / kind).iterdir() if not p.name.startswith(".")]
        return entry

    corrupt(only("traces") / PATHS_FILE, "truncate")
    corrupt(sorted((only("frames") / "image_2").glob("*.png"))[5], "garbage")
    corrupt(only("vo") / "vo.npz", "truncate")
    corrupt(sorted((only("worlds") / "meshes").glob("*.ply"))[0], "truncate")
    killed = c / "frames" / f".tmp-{only('frames').name}-{dead_pid()}-0123abcd"
    (killed / "image_2").mkdir(parents=True)
    (killed / "image_2" / "000000.png").write_bytes(b"half a frame")

    lines = Lines()
    with caplog.at_level(logging.INFO, logger="isac_sim.cache"):
        b = run_scenario(scn, out=tmp_path / "b", progress=False, log=lines)
    said = lines + [r.getMessage() for r in caplog.records]
    for kind in ("worlds", "traces", "frames", "vo"):
        assert sum(f"cache: {kind} entry" in s and "is corrupt" in s for s in said) == 1, kind
    assert not killed.exists()
    assert (b.run_dir / "metrics.json").read_bytes() == (a.run_dir / "metrics.json").read_bytes()
    for f in ("radio_measurements.parquet", "fused.tum", "vo.tum", "radio.tum"):
        assert (b.run_dir / f).read_bytes() == (a.run_dir / f).read_bytes(), f
    t = json.loads((b.run_dir / "timings.json").read_text())
    assert not t["trace_cache_hit"] and not t["frames_cache_hit"] and not t["vo_cache_hit"]
    for kind in cache.KINDS:
        assert cache.verify(only(kind), kind=kind, key=only(kind).name) is None
