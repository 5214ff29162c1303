"""numba keys a cached kernel on its own file only: the guard drops kernels compiled against an
older version of a kernel they call (stewart_rt/kernel_cache.py)."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from stewart_rt import kernel_cache

REPO = Path(__file__).resolve().parents[1]

CALLER = """
from numba import njit
from demo_kernels.callee import g

@njit(cache=True)
def f(x):
    return g(x)
"""
RUN = """
import sys
from pathlib import Path
if sys.argv[1] == "guarded":
    from stewart_rt.kernel_cache import drop_stale_kernel_caches
    drop_stale_kernel_caches(root=Path.cwd(), packages=("demo_kernels",))
from demo_kernels.caller import f
print(f(1.0))
"""


def _tree(tmp: Path, step: float) -> Path:
    pkg = tmp / "demo_kernels"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "caller.py").write_text(CALLER)
    _write_callee(tmp, step, bump=0)
    (tmp / "run.py").write_text(RUN)
    return tmp


def _write_callee(tmp: Path, step: float, bump: int) -> None:
    path = tmp / "demo_kernels" / "callee.py"
    path.write_text(f"from numba import njit\n\n@njit(cache=True)\ndef g(x):\n    return x + {step}\n")
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + bump * 10**9))  # a later edit, as git pull leaves it


def _run(tmp: Path, mode: str) -> float:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["PYTHONPATH"] = os.pathsep.join([str(tmp), str(REPO)])
    out = subprocess.run(
        [sys.executable, "run.py", mode], cwd=tmp, env=env, capture_output=True, text=True, timeout=120, check=True
    )
    return float(out.stdout.strip())


@pytest.mark.parametrize("mode, after_edit", [("bare", 2.0), ("guarded", 3.0)])
def test_an_edited_callee_reaches_its_cached_caller_only_with_the_guard(tmp_path, mode, after_edit):
    tree = _tree(tmp_path, 1.0)
    assert _run(tree, mode) == 2.0  # compiled and cached
    assert list((tree / "demo_kernels" / "__pycache__").glob("caller.f-*.nbi"))
    _write_callee(tree, 2.0, bump=10)
    # bare numba: the caller's cache still holds g(x) = x + 1 (the hazard); guarded: recompiled
    assert _run(tree, mode) == after_edit


def test_an_unchanged_tree_keeps_its_cache_and_numba_cache_dir_is_covered(tmp_path):
    tree = _tree(tmp_path / "src", 1.0)
    cache = tmp_path / "cache"
    env = {"NUMBA_CACHE_DIR": str(cache), "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    packages = ("demo_kernels",)
    assert kernel_cache.drop_stale_kernel_caches(tree, env, packages) == 0  # nothing cached yet; stamps written
    # a cache file where numba's user-provided locator puts this folder's kernels
    folder = str(tree / "demo_kernels")
    user = cache / f"demo_kernels_{hashlib.sha1(folder.encode()).hexdigest()}"
    user.mkdir(parents=True)
    (user / "caller.f-5.py311.nbi").write_bytes(b"x")
    local = tree / "demo_kernels" / "__pycache__"
    local.mkdir(exist_ok=True)
    (local / "caller.f-5.py311.nbi").write_bytes(b"x")
    assert kernel_cache.drop_stale_kernel_caches(tree, env, packages) == 0  # same sources: kept
    _write_callee(tree, 2.0, bump=10)
    assert kernel_cache.drop_stale_kernel_caches(tree, env, packages) == 2  # both places dropped
    assert not list(user.glob("*.nbi")) and not list(local.glob("*.nbi"))


def test_the_package_sets_its_stamp_at_import():
    import stewart_rt  # noqa: F401  (the guard ran at import)

    stamp = REPO / "stewart_rt" / "__pycache__" / kernel_cache.STAMP_NAME
    if os.access(REPO / "stewart_rt", os.W_OK):
        assert stamp.read_text() == kernel_cache.sources_fingerprint(REPO)


def test_index_files_look_where_numba_looks(tmp_path):
    """NUMBA_CACHE_DIR alone when set (numba's first locator), else beside the sources; the warm
    start skips its plant-compile child only when the integrator's index is there."""
    tree = _tree(tmp_path / "src", 1.0)
    source = tree / "demo_kernels" / "caller.py"
    name = f"caller.f-5.py{sys.version_info[0]}{sys.version_info[1]}.nbi"  # numba's index name
    no_wide = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    local = tree / "demo_kernels" / "__pycache__"
    local.mkdir()
    (local / name).write_bytes(b"x")
    (local / "caller.f-5.py27.nbi").write_bytes(b"x")  # another interpreter's index: not ours
    assert kernel_cache.index_files(source, "f", no_wide) == [local / name]
    cache = tmp_path / "cache"
    env = {**no_wide, "NUMBA_CACHE_DIR": str(cache)}
    assert kernel_cache.index_files(source, "f", env) == []  # numba would not look beside the sources
    user = cache / f"demo_kernels_{hashlib.sha1(str(tree / 'demo_kernels').encode()).hexdigest()}"
    user.mkdir(parents=True)
    (user / name).write_bytes(b"x")
    assert kernel_cache.index_files(source, "f", env) == [user / name]
    assert kernel_cache.index_files(source, "g", env) == []


def test_the_guard_covers_numbas_user_wide_folder_and_never_raises(tmp_path):
    tree = _tree(tmp_path / "src", 1.0)
    packages = ("demo_kernels",)
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    assert kernel_cache.drop_stale_kernel_caches(tree, env, packages) == 0
    assert not (tmp_path / "xdg").exists()  # no folder made in a home numba never used
    wide = tmp_path / "xdg" / "numba" / f"demo_kernels_{hashlib.sha1(str(tree / 'demo_kernels').encode()).hexdigest()}"
    wide.mkdir(parents=True)
    (wide / "caller.f-5.py311.nbi").write_bytes(b"x")
    _write_callee(tree, 2.0, bump=10)
    assert kernel_cache.drop_stale_kernel_caches(tree, env, packages) == 1
    stamp = tree / "demo_kernels" / "__pycache__" / kernel_cache.STAMP_NAME
    stamp.write_bytes(b"\xff\xfe not text")  # a damaged stamp: counted as stale, never an exception
    assert kernel_cache.drop_stale_kernel_caches(tree, env, packages) == 0
    assert stamp.read_text() == kernel_cache.sources_fingerprint(tree, packages)


def test_a_warm_start_needs_no_plant_compile_child(tmp_path, monkeypatch):
    from sim_plant.plant import Plant
    from stewart_rt.cli import warmup
    from stewart_rt.config.loader import load_preset

    Plant(load_preset("rotary"), engine="numba").step(1e-3)  # the integrator is cached now
    assert warmup.plant_kernels_cached()
    assert warmup.start_plant_compile() is None
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "empty"))
    assert not warmup.plant_kernels_cached()
    child = warmup.start_plant_compile()  # a cold cache: the child compiles on the other core
    assert child is not None
    child.kill()
    child.wait()
