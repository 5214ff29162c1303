"""Drop numba's cached kernels when any of the sources they were compiled from has changed.

numba keys each ``cache=True`` kernel on the source file that defines it, not on the files of
the kernels it calls and inlines. After ``git pull`` on an editable install that changes only
``core/dynamics.py``, ``control_step_kernel`` (cached from ``core/controllers.py``) would load
with the old model compiled in, and the daemon would run it without a word. So this module
fingerprints every source file that uses numba in the two packages that hold kernels (path,
size and mtime) and, when the fingerprint differs from the one stored beside the cache, deletes
this project's cache files first, wherever numba keeps them (beside the sources, under
``NUMBA_CACHE_DIR``, or numba's user-wide folder); numba then recompiles them (``stewart-rt
warmup`` does it ahead of time).

It runs once, at ``import stewart_rt`` (sim_plant imports it too), before any kernel is called:
numba reads a cache when a kernel is first called, not when its module is imported.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Mapping
from pathlib import Path

PACKAGES = ("stewart_rt", "sim_plant")
STAMP_NAME = "stewart-rt-kernel-sources.stamp"


def _package_dirs(root: Path, packages: tuple[str, ...]) -> list[Path]:
    return [root / name for name in packages if (root / name).is_dir()]


def sources_fingerprint(root: Path, packages: tuple[str, ...] = PACKAGES) -> str:
    """Hash of (relative path, size, mtime) of every ``.py`` file of the packages that uses numba.

    Only those: a kernel compiles in the kernels it calls and the module constants it reads,
    all of which live in such files, while an edit to the CLI or the docs' code must not cost
    every developer a full recompile.
    """
    digest = hashlib.sha1()
    for folder in _package_dirs(root, packages):
        for path in sorted(folder.rglob("*.py")):
            if b"njit" not in path.read_bytes():
                continue
            st = path.stat()
            digest.update(f"{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def _source_dirs(root: Path, packages: tuple[str, ...]) -> list[Path]:
    return sorted({path.parent for folder in _package_dirs(root, packages) for path in folder.rglob("*.py")})


def _numba_subpath(folder: Path) -> str:
    """numba's folder name under ``NUMBA_CACHE_DIR`` for sources in ``folder``."""
    path = os.path.abspath(folder)
    return f"{os.path.basename(path)}_{hashlib.sha1(path.encode()).hexdigest()}"


def _user_wide_cache(environ: Mapping[str, str]) -> Path:
    """numba's user-wide cache folder ($XDG_CACHE_HOME/numba, else ~/.cache/numba)."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(environ.get("HOME") or os.path.expanduser("~"), ".cache")
    return Path(base) / "numba"


def index_files(source: Path, qualname: str, environ: dict[str, str] | None = None) -> list[Path]:
    """numba's index files of the cached kernel ``qualname`` defined in ``source``, wherever numba
    keeps them. After :func:`drop_stale_kernel_caches` every one left was built from the current
    sources (it may still lack a signature nobody has compiled yet)."""
    env = os.environ if environ is None else environ
    folder = Path(os.path.abspath(source)).parent
    user = env.get("NUMBA_CACHE_DIR")
    # numba uses NUMBA_CACHE_DIR alone when it is set, else beside the sources, else user-wide
    if user:
        places = [Path(user) / _numba_subpath(folder)]
    else:
        places = [folder / "__pycache__", _user_wide_cache(env) / _numba_subpath(folder)]
    pattern = f"{Path(source).stem}.{qualname}-*.py{sys.version_info[0]}{sys.version_info[1]}.nbi"
    return [path for place in places for path in sorted(place.glob(pattern))]


def _cache_roots(root: Path, environ: dict[str, str], packages: tuple[str, ...]) -> list[tuple[Path, list[Path]]]:
    """(stamp file, the folders numba caches this project's kernels in) per place numba may use:
    ``__pycache__`` beside the sources, and ``NUMBA_CACHE_DIR`` when set (numba's user-provided
    locator: one ``<folder name>_<sha1 of its path>`` per source folder)."""
    dirs = _source_dirs(root, packages)
    tag = hashlib.sha1(str(root).encode()).hexdigest()[:12]
    places = [(root / packages[0] / "__pycache__" / STAMP_NAME, [d / "__pycache__" for d in dirs])]
    # numba's user-wide locator, for a read-only tree without NUMBA_CACHE_DIR (appdirs' Linux
    # path); only where numba has made it, so an import never creates folders in a home
    wide = _user_wide_cache(environ)
    if wide.is_dir():
        places.append((wide / f"{STAMP_NAME}.{tag}", [wide / _numba_subpath(d) for d in dirs]))
    user = environ.get("NUMBA_CACHE_DIR")
    if user:
        places.append((Path(user) / f"{STAMP_NAME}.{tag}", [Path(user) / _numba_subpath(d) for d in dirs]))
    return places


def drop_stale_kernel_caches(
    root: Path | None = None, environ: dict[str, str] | None = None, packages: tuple[str, ...] = PACKAGES
) -> int:
    """Delete this project's numba cache files if the sources changed since they were written.

    Returns how many files it deleted. Never raises: a folder it cannot read or write leaves
    numba's own (per-file) invalidation in charge.
    """
    env = dict(os.environ) if environ is None else environ
    # numba names cache folders by os.path.abspath of the sources (symlinks kept), so do we
    root = Path(os.path.abspath(__file__)).parents[1] if root is None else root
    try:
        fingerprint = sources_fingerprint(root, packages)
        places = _cache_roots(root, env, packages)
    except (OSError, ValueError):  # ValueError: an undecodable name or stamp
        return 0
    removed = 0
    for stamp, folders in places:
        try:
            if stamp.read_text() == fingerprint:
                continue
        except (OSError, ValueError):
            pass
        try:
            for folder in folders:
                for pattern in ("*.nbi", "*.nbc"):
                    for path in folder.glob(pattern):
                        path.unlink(missing_ok=True)
                        removed += 1
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.write_text(fingerprint)
        except (OSError, ValueError):
            continue
    return removed
