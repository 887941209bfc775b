"""Find a usable libLLVM for Dr.Jit's CPU backend and select Mitsuba variants.

Dr.Jit's LLVM backend needs libLLVM >= 16 (libLLVM 15 aborts the first trace with
``Cannot select ... fmaximum``). This module is the one place that finds such a library, points
``DRJIT_LIBLLVM_PATH`` at it *before* mitsuba is imported, and selects the Mitsuba variant.

``python -m isac_sim.llvm --ensure`` is what ``make setup`` runs: it installs Debian's
``libllvm19`` when none is found and it runs as root, and otherwise prints the one command to run.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from .geometry import EnvironmentProblem

MIN_LLVM_MAJOR = 16
RADIO_VARIANT = "llvm_ad_mono_polarized"
RGB_VARIANT = "llvm_ad_rgb"
INSTALL_HINT = "sudo apt-get update && sudo apt-get install -y libllvm19"

_SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)


def llvm_major(path: str | os.PathLike) -> int | None:
    """Return the LLVM major version encoded in a library file name, or None if it has none."""
    name = Path(path).name
    m = re.match(r"^libLLVM\.so\.(\d+)", name) or re.match(r"^libLLVM-(\d+)", name)
    if m:
        return int(m.group(1))
    # versioned folders such as /usr/lib/llvm-19/lib/libLLVM.so
    m = re.search(r"llvm-(\d+)", str(path))
    return int(m.group(1)) if m else None


def candidate_libraries(search_dirs: tuple[str, ...] = _SEARCH_DIRS) -> list[tuple[int, str]]:
    """Return ``(major, path)`` of every libLLVM found in the usual folders, newest first."""
    found: dict[str, tuple[int, str]] = {}
    patterns = []
    for d in search_dirs:
        patterns += [f"{d}/libLLVM*.so*", f"{d}/libLLVM*.dylib"]
    patterns += ["/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib/llvm-*/lib/libLLVM.so"]
    for pat in patterns:
        for p in glob.glob(pat):
            major = llvm_major(p)
            if major is None or not os.path.isfile(p):
                continue
            real = os.path.realpath(p)
            # prefer the most specific name (libLLVM.so.19.1 over a libLLVM-19.so symlink)
            if real not in found or len(Path(p).name) > len(Path(found[real][1]).name):
                found[real] = (major, p)
    return sorted(found.values(), key=lambda t: (-t[0], t[1]))


def find_libllvm() -> str:
    """Return the path of a libLLVM >= 16, honouring ``DRJIT_LIBLLVM_PATH``.

    Raises :class:`EnvironmentProblem` naming the fix when none is usable.
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if not os.path.isfile(env):
            raise EnvironmentProblem(
                f"DRJIT_LIBLLVM_PATH={env} does not exist (fix: unset it, or point it at a "
                f"libLLVM >= {MIN_LLVM_MAJOR}, e.g. after `{INSTALL_HINT}`)")
        major = llvm_major(env)
        if major is not None and major < MIN_LLVM_MAJOR:
            raise EnvironmentProblem(
                f"DRJIT_LIBLLVM_PATH={env} is LLVM {major}; Dr.Jit needs >= {MIN_LLVM_MAJOR} "
                f"(fix: `{INSTALL_HINT}` and unset DRJIT_LIBLLVM_PATH)")
        return env
    for major, path in candidate_libraries():
        if major >= MIN_LLVM_MAJOR:
            return path
    raise EnvironmentProblem(
        f"no libLLVM >= {MIN_LLVM_MAJOR} found for Dr.Jit's CPU backend "
        f"(fix: `{INSTALL_HINT}`, or set DRJIT_LIBLLVM_PATH to one)")


def configure_llvm() -> str:
    """Set ``DRJIT_LIBLLVM_PATH`` (if unset) to a usable libLLVM; return the path used."""
    if "mitsuba" in sys.modules and "DRJIT_LIBLLVM_PATH" not in os.environ:
        # Too late to steer Dr.Jit; it already picked a library (or failed).
        return ""
    path = find_libllvm()
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


def cuda_available() -> bool:
    """Return True when an NVIDIA driver is present (a CUDA variant can be used)."""
    return shutil.which("nvidia-smi") is not None or os.path.exists("/proc/driver/nvidia/version")


def use_variant(kind: str = "radio", *, device: str = "cpu"):
    """Import mitsuba with the variant for ``kind`` ("radio" or "rgb") and return the module.

    ``device="cuda"`` selects the CUDA variant (``cuda_ad_mono_polarized`` / ``cuda_ad_rgb``) and
    fails clearly when no GPU is present; ``"auto"`` picks CUDA when present, else LLVM.
    """
    if kind not in ("radio", "rgb"):
        raise ValueError(f"kind must be 'radio' or 'rgb', not {kind!r}")
    if device not in ("cpu", "cuda", "auto"):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'auto', not {device!r}")
    if device == "auto":
        device = "cuda" if cuda_available() else "cpu"
    if device == "cuda" and not cuda_available():
        raise EnvironmentProblem("device 'cuda' asked for but no NVIDIA GPU found (fix: use device: cpu)")
    if device == "cpu":
        configure_llvm()
    import mitsuba as mi  # noqa: PLC0415 -- must follow configure_llvm()

    suffix = "mono_polarized" if kind == "radio" else "rgb"
    variant = f"{'cuda' if device == 'cuda' else 'llvm'}_ad_{suffix}"
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi


def _ensure() -> int:
    try:
        path = find_libllvm()
        print(f"libLLVM ok: {path}")
        return 0
    except EnvironmentProblem as err:
        apt = shutil.which("apt-get")
        if apt and hasattr(os, "geteuid") and os.geteuid() == 0:
            print(f"{err}; installing Debian's libllvm19 ...", flush=True)
            env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
            subprocess.run([apt, "update", "-qq"], check=False, env=env)
            rc = subprocess.run([apt, "install", "-y", "-qq", "libllvm19"], env=env).returncode
            if rc == 0:
                os.environ.pop("DRJIT_LIBLLVM_PATH", None)
                print(f"libLLVM ok: {find_libllvm()}")
                return 0
        print(f"error: {err}", file=sys.stderr)
        print(f"run: {INSTALL_HINT}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    if "--ensure" in sys.argv[1:]:
        sys.exit(_ensure())
    print(find_libllvm())
