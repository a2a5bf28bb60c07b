"""Handing freed heap back to the operating system (glibc keeps large freed blocks otherwise)."""

from __future__ import annotations

import ctypes
import threading

_libc: ctypes.CDLL | None | bool = None
_lock = threading.Lock()


M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter numbers
MMAP_THRESHOLD = 1 << 20


def _lib() -> ctypes.CDLL | None:
    global _libc
    with _lock:
        if _libc is None:
            try:
                _libc = ctypes.CDLL(None)  # this process's own symbols: libc's, where it is glibc
            except OSError:
                _libc = False
    return _libc or None


def keep_large_blocks_separate() -> None:
    """Blocks of 1 MB and more get their own mapping, returned to the system when freed.

    glibc raises this threshold by itself up to 32 MB after the first large free, after which an
    upload's 512 KiB parts, its assembled bytes and the decoded ride all come from the main heap
    and leave holes that stay in the RSS. Fixing it at 1 MB costs one mmap per large block,
    which the 60 Hz loop never allocates."""
    lib = _lib()
    if lib is not None and hasattr(lib, "mallopt"):
        lib.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)


def give_back_memory() -> None:
    """malloc_trim(0): without it a closed tab's 32 MB ride stayed in the server's RSS, and a
    worker that decoded one kept its peak. Takes a few ms; ctypes releases the GIL for the call,
    but call it off the 60 Hz thread all the same. A no-op where there is no glibc."""
    lib = _lib()
    if lib is not None and hasattr(lib, "malloc_trim"):
        lib.malloc_trim(0)
