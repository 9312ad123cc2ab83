"""The C allocator's settings for a training run (:func:`keep_freed_memory`).

Every training step of the shape prior and of the detector allocates and frees tensors of a
few megabytes. With glibc's default settings, freed blocks of that size go back to the
operating system (``munmap``, or a trim of the heap) and the next step maps them again, page by
page: the page faults cost ``mbw lift`` about 10 s of system time in its 90 s (docs/benchmarks.md,
"`mbw lift` speed: the allocator, and a shorter schedule"). :func:`keep_freed_memory` raises
glibc's mmap and trim thresholds so that the process keeps freed memory for its next step. Results
do not change; only the system time does. The commands that train or run networks call it first
(:data:`mbw.cli.KEEP_FREED_MEMORY`); a long-lived process such as the labeling server does not,
so that it gives memory back after a peak.
"""

from __future__ import annotations

import ctypes
import os
import sys

__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "keep_freed_memory"]

#: blocks below this size come from the heap, and are reused there once freed (glibc: mmap'ed above 128 KiB)
MMAP_THRESHOLD = 256 * 1024 * 1024
#: free memory at the top of the heap is given back to the system only above this size
TRIM_THRESHOLD = 1024 * 1024 * 1024

_M_TRIM_THRESHOLD = -1  # glibc's <malloc.h>
_M_MMAP_THRESHOLD = -3
_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")


def keep_freed_memory(mmap_threshold: int = MMAP_THRESHOLD, trim_threshold: int = TRIM_THRESHOLD) -> bool:
    """Raise glibc's mmap and trim thresholds for this process; whether they were set.

    Nothing is done (False) off Linux, with a C library other than glibc, or when the user
    already set the allocator through ``GLIBC_TUNABLES=glibc.malloc...`` or the ``MALLOC_*_``
    variables: theirs stay."""
    if not sys.platform.startswith("linux"):
        return False
    if any(k in os.environ for k in _ENV) or "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the process's own C library, no search for it
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    mmap_set = bool(mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold)))
    return mmap_set and bool(mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))
