"""The on-disk cache of the expensive stages: worlds, ray traces, camera frames and VO results.

Layout: one folder per entry, ``cache_dir/<kind>/<key>/``, with the files the stage wrote and a
manifest, ``.manifest.json``: every file's path (relative, ``/``-separated), size [B] and
sha256. ``kind`` is one of :data:`KINDS`; ``key`` a hash of everything the stage reads (each
stage computes its own: :func:`isac_sim.world.build.world_key`,
:func:`isac_sim.radio.trace.trace_key`, :func:`isac_sim.camera.render.sequence_key`, ...).

:func:`entry` is the one way in. On a miss it calls the stage's ``write(tmp)`` on a fresh
temporary folder ``.tmp-<key>-<pid>-<tag>-<host>``, writes the manifest last and renames the
folder into place (atomic: a reader, in this process or another, sees no entry or a complete
one; the loser of a race discards its copy). On a hit it checks every file against the
manifest (size, then content hash): an entry that fails -- a truncated or overwritten file, a
missing file, no manifest (a partial copy, or an entry of an older isac-sim) -- is logged in one
line, removed and recomputed. Temporary folders left by processes that died (their pid is in
the name; checked with ``os.kill(pid, 0)`` on this host) or older than :data:`STALE_AGE_S`
are removed on the next access of that kind. :func:`cache_info` and :func:`clean` back
``isac-sim cache info|clean``.

Cost of the check: reading and hashing every file of the entry, measured 0.17 s for a frame
folder of 555 PNGs of 640x192 (72 MB, in the page cache) on a 2-core VM; worlds, traces and VO
results are a few MB at most.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import shutil
import socket
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

KINDS = ("worlds", "traces", "frames", "vo")
"""The entry kinds, each a sub-folder of the cache folder."""
MANIFEST = ".manifest.json"
"""The manifest's file name inside an entry (written last)."""
MANIFEST_FORMAT = 1
STALE_AGE_S = 24 * 3600.0
"""A temporary folder untouched for this long [s] is removed whoever made it (a pid reused
by another process, a host that never came back)."""
LEGACY_TMP_AGE_S = 3600.0
"""Age [s] after which a ``tmp*.tmp`` file of an older isac-sim's trace writer is removed."""
TMP_PREFIX = ".tmp-"

_log = logging.getLogger(__name__)
_TMP_RE = re.compile(r"^\.tmp-(?P<name>.*)-(?P<pid>\d+)-(?P<tag>[0-9a-f]{8})"
                     r"(?:-(?P<host>[0-9a-f]{6}))?$")
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:6]

Log = Callable[[str], object]


# ----------------------------------------------------------------------------- atomic folders
def user_cache_dir() -> Path:
    """Return the user's isac-sim cache folder, ``${XDG_CACHE_HOME:-~/.cache}/isac-sim``:
    where long-lived generated data (VO datasets, training work folders) goes by default, out
    of any checkout so it survives a fresh clone."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "isac-sim"


def _tmp_name(name: str) -> str:
    return f"{TMP_PREFIX}{name}-{os.getpid()}-{uuid.uuid4().hex[:8]}-{_HOST}"


def materialise(folder: Path, write: Callable[[Path], object]) -> Path:
    """Make ``folder`` by calling ``write(tmp)`` on a fresh temporary folder, then renaming it.

    Returns ``folder`` at once when it exists (no check: :func:`entry` checks). Safe under
    concurrent processes: the rename is atomic, so a reader sees either no folder or a complete
    one; the loser of a race discards its copy and uses the winner's. A failing ``write``
    leaves nothing behind.
    """
    folder = Path(folder)
    if folder.is_dir():
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.parent / _tmp_name(folder.name)
    try:
        tmp.mkdir()
        write(tmp)
        try:
            os.rename(tmp, folder)
        except OSError:
            if not folder.is_dir():  # not a lost race: a real failure
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


def _discard(path: Path) -> None:
    """Remove an entry (folder or stray file): renamed away first, so it vanishes at once."""
    if path.is_dir() and not path.is_symlink():
        gone = path.parent / _tmp_name(path.name)
        try:
            os.rename(path, gone)
        except OSError:  # already removed by someone else
            return
        shutil.rmtree(gone, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


@contextlib.contextmanager
def _locked(kind_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``kind_dir`` (POSIX ``flock``; no lock elsewhere)."""
    try:
        import fcntl  # noqa: PLC0415  (POSIX only)
    except ImportError:
        yield
        return
    kind_dir.mkdir(parents=True, exist_ok=True)
    with open(kind_dir / ".lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


# ----------------------------------------------------------------------------- manifests
def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _files(folder: Path) -> list[str]:
    """Return every regular file under ``folder`` but the manifest, relative, sorted."""
    out = []
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        rel = Path(root).relative_to(folder)
        out += [(rel / n).as_posix() for n in names if not (root == str(folder) and n == MANIFEST)]
    return sorted(out)


def write_manifest(folder: Path, kind: str, key: str) -> dict:
    """Write ``folder``'s manifest (every file's size [B] and sha256) and return it."""
    folder = Path(folder)
    files = {}
    for rel in _files(folder):
        p = folder / rel
        files[rel] = {"size": p.stat().st_size, "sha256": _sha256(p)}
    man = {"format": MANIFEST_FORMAT, "kind": kind, "key": key,
           "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "files": files}
    (folder / MANIFEST).write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    return man


def verify(folder: Path, *, kind: str | None = None, key: str | None = None,
           hashes: bool = True) -> str | None:
    """Return what is wrong with the entry ``folder`` (a short phrase, e.g. ``"image_2/000003.png
    is 812 B, not 40213 B"``), or None if it is whole.

    Checks the manifest (present, readable, of this ``kind``/``key`` when given) and every file
    it lists: present, of its size and, with ``hashes``, of its sha256.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return "not a folder"
    try:
        man = json.loads((folder / MANIFEST).read_text())
        files = man["files"]
        fmt = man["format"]
    except FileNotFoundError:
        return "no manifest: a partial copy, or an entry of an older isac-sim"
    except (OSError, ValueError, KeyError, TypeError):
        return "unreadable manifest"
    if fmt != MANIFEST_FORMAT:
        return f"manifest format {fmt!r}"
    if ((kind is not None and man.get("kind") != kind)
            or (key is not None and man.get("key") != key)):
        return f"the manifest of {man.get('kind')}/{man.get('key')}"
    if not files:
        return "no files"
    for rel, want in files.items():
        p = folder / rel
        try:
            size = p.stat().st_size
        except OSError:
            return f"{rel} missing"
        if size != want["size"]:
            return f"{rel} is {size} B, not {want['size']} B"
        if hashes:
            try:
                digest = _sha256(p)
            except OSError:  # removed meanwhile (a repair in another process), unreadable
                return f"{rel} unreadable"
            if digest != want["sha256"]:
                return f"{rel} changed: content hash"
    return None


# ----------------------------------------------------------------------------- stale temporaries
def _pid_alive(pid: int) -> bool:
    if os.name == "nt":  # os.kill(pid, 0) would terminate the process there: rely on age
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: alive, someone else's
        return True
    return True


def _age_s(path: Path, now: float) -> float:
    """Seconds since ``path`` or one of its direct children last changed."""
    try:
        t = path.stat().st_mtime
        if path.is_dir():
            with os.scandir(path) as it:
                for e in it:
                    with contextlib.suppress(OSError):
                        t = max(t, e.stat(follow_symlinks=False).st_mtime)
    except OSError:
        return 0.0
    return now - t


def is_stale(path: Path, *, now: float | None = None, max_age_s: float = STALE_AGE_S) -> bool:
    """Return whether ``path`` is a temporary folder (or an older isac-sim's temporary file)
    that no live process is writing: its process (pid in the name) is gone on this host, or it
    is older than ``max_age_s``."""
    now = time.time() if now is None else now
    name = path.name
    m = _TMP_RE.match(name)
    if m is not None:
        here = m["host"] is None or m["host"] == _HOST  # no host tag: an older isac-sim's, local
        if here and not _pid_alive(int(m["pid"])):
            return True
        return _age_s(path, now) > max_age_s
    if name.startswith("tmp") and name.endswith(".tmp"):  # tempfile.mkstemp of older traces
        return _age_s(path, now) > min(max_age_s, LEGACY_TMP_AGE_S)
    return False


def _is_tmp(name: str) -> bool:
    return name.startswith(TMP_PREFIX) or (name.startswith("tmp") and name.endswith(".tmp"))


def remove_stale(kind_dir: Path, *, log: Log | None = None, now: float | None = None,
                 max_age_s: float = STALE_AGE_S) -> list[Path]:
    """Remove the stale temporary folders (:func:`is_stale`) in ``kind_dir``; return them."""
    kind_dir = Path(kind_dir)
    try:
        with os.scandir(kind_dir) as it:
            cand = [Path(e.path) for e in it if _is_tmp(e.name)]
    except FileNotFoundError:
        return []
    gone = [p for p in cand if is_stale(p, now=now, max_age_s=max_age_s)]
    for p in gone:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                p.unlink()
    if gone:
        say = log if log is not None else _log.info
        say(f"cache: removed {len(gone)} temporary folder(s) of killed runs in "
                           f"{kind_dir}")
    return gone


# ----------------------------------------------------------------------------- the entry point
def entry(cache_dir: str | os.PathLike, kind: str, key: str, write: Callable[[Path], object],
          *, log: Log | None = None) -> tuple[Path, bool]:
    """Return ``(folder, hit)``: the checked entry ``cache_dir/kind/key/``, made on a miss.

    ``write(tmp)`` writes the entry's files into the empty folder ``tmp`` (called only on a
    miss, or when the entry is corrupt); the manifest is added after it, and the folder renamed
    into place atomically. ``hit`` is True when a whole entry was there. A corrupt or partial
    entry is reported by one line through ``log`` (default: a ``logging`` warning), removed and
    made again; stale temporary folders of that kind are removed first.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown cache kind {kind!r}: one of {', '.join(KINDS)}")
    if not key or "/" in key or key.startswith("."):
        raise ValueError(f"bad cache key {key!r}")
    kind_dir = Path(cache_dir) / kind
    remove_stale(kind_dir, log=log)
    folder = kind_dir / key
    if os.path.lexists(folder):
        problem = verify(folder, kind=kind, key=key)
        if problem is None:
            _touch(folder)
            return folder, True
        with _locked(kind_dir):  # one repair at a time: never remove an entry just remade
            problem = verify(folder, kind=kind, key=key) if os.path.lexists(folder) else None
            if problem is None and folder.is_dir():
                return folder, True
            if problem is not None:
                say = log if log is not None else _log.warning
                say(f"cache: {kind} entry {key} is corrupt ({problem}); recomputing it")
                _discard(folder)

    def write_entry(tmp: Path) -> None:
        write(tmp)
        write_manifest(tmp, kind, key)

    materialise(folder, write_entry)
    return folder, False


def lookup(cache_dir: str | os.PathLike, kind: str, key: str) -> Path | None:
    """Return the whole entry ``cache_dir/kind/key/`` (checked as :func:`entry` checks it), or
    None when it is missing or corrupt (left for :func:`entry` to report and make again)."""
    kind_dir = Path(cache_dir) / kind
    remove_stale(kind_dir)
    folder = kind_dir / key
    if not os.path.lexists(folder) or verify(folder, kind=kind, key=key) is not None:
        return None
    _touch(folder)
    return folder


def _touch(folder: Path) -> None:
    """Mark the entry used now (its manifest's mtime: what ``clean --older-than`` reads)."""
    with contextlib.suppress(OSError):  # a read-only cache is fine
        os.utime(folder / MANIFEST)


# ----------------------------------------------------------------------------- info and clean
@dataclass
class KindInfo:
    """One kind's share of the cache: ``entries`` (whole or not), ``bytes`` [B] of all its
    files, ``invalid`` entries (no or unreadable manifest, or failing :func:`verify` when
    checked), ``tmp`` temporary folders (``stale`` of them removable)."""

    kind: str
    entries: int = 0
    bytes: int = 0
    invalid: int = 0
    tmp: int = 0
    stale: int = 0


def _size(path: Path) -> int:
    if not path.is_dir() or path.is_symlink():
        return path.lstat().st_size
    n = 0
    for root, _, names in os.walk(path):
        for f in names:
            with contextlib.suppress(OSError):
                n += os.lstat(os.path.join(root, f)).st_size
    return n


def _items(kind_dir: Path) -> list[Path]:
    try:
        with os.scandir(kind_dir) as it:
            return sorted(Path(e.path) for e in it if e.name != ".lock")
    except FileNotFoundError:
        return []


def last_used(path: Path) -> float:
    """Return when the entry was last made or used [s since the epoch]."""
    for p in (path / MANIFEST, path):
        with contextlib.suppress(OSError):
            return p.stat().st_mtime
    return 0.0


def cache_info(cache_dir: str | os.PathLike, *, check: bool = False) -> list[KindInfo]:
    """Return a :class:`KindInfo` per kind of ``cache_dir`` (``check``: hash every file)."""
    out = []
    for kind in KINDS:
        k = KindInfo(kind)
        for p in _items(Path(cache_dir) / kind):
            k.bytes += _size(p)
            if _is_tmp(p.name):
                k.tmp += 1
                k.stale += is_stale(p)
                continue
            k.entries += 1
            k.invalid += verify(p, kind=kind, key=p.name, hashes=check) is not None
        out.append(k)
    return out


def clean(cache_dir: str | os.PathLike, *, kinds: tuple[str, ...] | None = None,
          older_than_s: float | None = None, dry_run: bool = False,
          now: float | None = None) -> dict[str, tuple[int, int]]:
    """Remove the entries of ``kinds`` (default all) not used for ``older_than_s`` [s] (default:
    all of them), and the stale temporary folders of those kinds. Returns ``{kind: (entries
    removed, bytes freed)}``; ``dry_run`` only counts. Temporary folders of live runs stay.
    """
    now = time.time() if now is None else now
    out = {}
    for kind in kinds or KINDS:
        if kind not in KINDS:
            raise ValueError(f"unknown cache kind {kind!r}: one of {', '.join(KINDS)}")
        n = size = 0
        for p in _items(Path(cache_dir) / kind):
            if _is_tmp(p.name):
                if not is_stale(p, now=now):
                    continue
            elif older_than_s is not None and now - last_used(p) <= older_than_s:
                continue
            size += _size(p)
            n += not _is_tmp(p.name)
            if not dry_run:
                _discard(p)
        out[kind] = (n, size)
    return out
