"""Process-level CPU settings for training and inference of the learned baselines.

glibc returns freed blocks above a dynamic threshold (at most 32 MB) to the operating system at
once and trims the top of the heap as soon as 128 kB to 64 MB are free. A training step allocates
and frees hundreds of megabytes of activations, so with the defaults every step faults its
memory back in page by page: on the development machine that was a third of the step time, spent
in the kernel. ``configure_cpu_allocator`` raises both thresholds so that freed activations are
reused. It changes no result, only where memory comes from.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import platform
from typing import Final

# mallopt parameters (malloc.h): M_TRIM_THRESHOLD = -1, M_MMAP_THRESHOLD = -3.
_M_TRIM_THRESHOLD: Final = -1
_M_MMAP_THRESHOLD: Final = -3
MMAP_THRESHOLD_BYTES: Final = 32 << 20  # glibc's ceiling for M_MMAP_THRESHOLD on 64-bit systems
TRIM_THRESHOLD_BYTES: Final = (
    1 << 31
) - 1  # free heap kept before it is returned to the system (mallopt takes an int)


@functools.cache
def configure_cpu_allocator() -> bool:
    """Let glibc's malloc keep and reuse freed activation memory (once per process).

    Blocks up to 32 MB come from the heap instead of fresh ``mmap`` regions, and up to 2 GB of
    free heap is kept (a step at paper scale frees more than 1 GB). Elsewhere than on Linux with glibc this does nothing.

    Returns:
        Whether the settings were applied.
    """
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return False
    ok_mmap = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    ok_trim = libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
    return ok_mmap and ok_trim
