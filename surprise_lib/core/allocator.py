"""Keep freed memory for the next tensor: glibc's ``malloc`` tuned for training.

An epoch allocates and frees the same large tensors over and over (a
batch of 16 cart-pole members' hidden activations is 8.7 MB). glibc hands
allocations this large to ``mmap`` and gives them back to the system when
they are freed, so every new tensor starts on fresh pages and pays a page
fault per 4 KB before its first number is written. Raising the thresholds
for ``mmap`` and for trimming the heap keeps the freed memory in the
process, where the next tensor of that size reuses it. The arithmetic is
untouched: torch aligns every tensor to 64 bytes either way.
"""

from __future__ import annotations

import ctypes
import ctypes.util

#: ``mallopt``'s parameter numbers (glibc's malloc.h).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: Allocations up to this size come from the heap: glibc's largest mmap
#: threshold on 64-bit systems (a cart-pole batch's activations are 8.7 MB,
#: HalfCheetah's 12.8 MB).
MMAP_THRESHOLD = 32 << 20
#: Up to this much free memory at the heap's top stays with the process.
TRIM_THRESHOLD = 1 << 30

_done = False


def reuse_freed_memory() -> bool:
    """Tune glibc's ``malloc`` (once per process) as the module docstring says.

    Returns whether it took effect: False where the C library is not glibc
    (macOS, musl), which keeps its own behaviour.
    """
    global _done
    if _done:
        return True
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    _done = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )
    return _done
