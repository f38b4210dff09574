"""
Keep freed memory in the process for reuse (glibc's ``malloc`` settings), so that a training step does not pay the
kernel for fresh pages.

A CRAR gradient step allocates and frees tens of MB of activations and gradients (the 48×48 feature maps of the
encoder, for 96 images). With glibc's defaults, large blocks are returned to the kernel when freed (``munmap``, or a
trim of the heap top) and the next step takes page faults to get them back (thousands per key-maze step in a
process training one model: ``python -m benchmarks.step --baseline ed6c3d9 --quick``, "page faults / step", this
tree against a baseline commit without these settings). Raising ``M_MMAP_THRESHOLD`` and
``M_TRIM_THRESHOLD`` keeps those blocks in the heap instead, at the cost of the process holding up to
:data:`TRIM_THRESHOLD` bytes of freed memory. Nothing is computed differently.

:func:`keep_freed_memory` is called once when a CRAR model is set up. It is process-wide and does nothing on other C
libraries (macOS, Windows, musl) or when the environment variable ``SB3_CRAR_MALLOC_TUNING=0`` is set.
"""

import ctypes
import ctypes.util
import os
import sys

#: ``mallopt`` parameters of glibc's ``malloc.h``.
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
#: Blocks up to this size come from the heap (glibc's maximum for a fixed threshold on 64-bit systems).
MMAP_THRESHOLD = 32 * 1024**2
#: Freed memory at the top of the heap is given back to the kernel only above this size.
TRIM_THRESHOLD = 256 * 1024**2
#: Extra memory asked from the kernel whenever the heap grows.
TOP_PAD = 64 * 1024**2
#: Set to ``0`` to leave the C library's defaults alone.
ENV_VARIABLE = "SB3_CRAR_MALLOC_TUNING"

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """
    Apply the settings above to glibc's ``malloc`` (once per process).

    :return: whether the settings are in effect
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get(ENV_VARIABLE, "1") == "0" or not sys.platform.startswith("linux"):
        return _applied
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return _applied
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    settings = ((M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_TOP_PAD, TOP_PAD))
    _applied = all(mallopt(param, value) == 1 for param, value in settings)
    return _applied
