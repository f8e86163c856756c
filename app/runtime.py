"""Process-wide settings of the ``strider`` command (and the benchmarks): the C allocator's thresholds.

The tracker evaluates Eq. 2–4 on arrays of 0.1–2 MB thousands of times a second. With glibc's defaults,
blocks that size are mapped fresh from the kernel on every allocation and returned on every free, so
each temporary array pays its page faults again — measured here, that is over half of the time of a
batched cost evaluation (``tracking.phase_search.pose_costs``: 7.9 → 3.4 ms). Raising the mmap and trim
thresholds keeps freed blocks in the process for reuse. Elsewhere than glibc this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3


def tune_allocator(threshold_bytes: int = 256 * 2**20, top_pad_bytes: int = 64 * 2**20) -> bool:
    """Keep freed blocks up to ``threshold_bytes`` in the process (glibc ``mallopt``); True if applied."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, threshold_bytes) and mallopt(_M_TRIM_THRESHOLD, threshold_bytes)
                and mallopt(_M_TOP_PAD, top_pad_bytes))
