"""libLLVM discovery for Dr.Jit: version parsing, the env override, and clear failures."""

import pytest

from isac_sim import llvm
from isac_sim.geometry import EnvironmentProblem


@pytest.mark.parametrize("path, major", [
    ("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", 19), ("/usr/lib/libLLVM-15.so.1", 15),
    ("/usr/lib/libLLVM-14.0.6.so.1", 14), ("/usr/lib/llvm-17/lib/libLLVM.so", 17),
    ("/opt/x/libLLVM.dylib", None)])
def test_major_version_from_the_file_name(path, major):
    assert llvm.llvm_major(path) == major


def test_newest_library_first_and_old_ones_skipped(tmp_path, monkeypatch):
    for name in ("libLLVM-15.so.1", "libLLVM.so.19.1", "libLLVM-16.so"):
        (tmp_path / name).write_bytes(b"")
    # the search also looks in /usr/lib/llvm-*/: keep only what this test planted
    found = [c for c in llvm.candidate_libraries((str(tmp_path),)) if c[1].startswith(str(tmp_path))]
    assert [m for m, _ in found] == [19, 16, 15]
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(llvm, "candidate_libraries", lambda: found)
    assert llvm.find_libllvm().endswith("libLLVM.so.19.1")
    monkeypatch.setattr(llvm, "candidate_libraries", lambda: [m for m in found if m[0] < 16])
    with pytest.raises(EnvironmentProblem, match="apt-get install -y libllvm19"):
        llvm.find_libllvm()


def test_env_override_is_honoured_and_checked(tmp_path, monkeypatch):
    good = tmp_path / "libLLVM.so.18.1"
    good.write_bytes(b"")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(good))
    assert llvm.find_libllvm() == str(good)
    old = tmp_path / "libLLVM-15.so.1"
    old.write_bytes(b"")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(old))
    with pytest.raises(EnvironmentProblem, match="LLVM 15"):
        llvm.find_libllvm()
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "missing.so"))
    with pytest.raises(EnvironmentProblem, match="does not exist"):
        llvm.find_libllvm()


def test_this_machine_has_a_usable_library_and_radio_variant():
    mi = llvm.use_variant("radio")
    assert mi.variant() == llvm.RADIO_VARIANT
    with pytest.raises(ValueError, match="kind"):
        llvm.use_variant("infrared")
