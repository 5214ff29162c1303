"""stewart-rt: a real-time servo controller for 6-DOF rotary-servo Stewart platforms."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("stewart-rt")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

# Before any kernel runs: numba's cache would otherwise keep kernels compiled against older
# versions of the kernels they call (stewart_rt/kernel_cache.py).
from stewart_rt.kernel_cache import drop_stale_kernel_caches

drop_stale_kernel_caches()
