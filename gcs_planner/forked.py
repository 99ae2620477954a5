"""Two cores for one computation: half of it in a forked child, writing into shared memory.

Planning runs in one Python process, and most of its work holds the GIL, so threads do not help; a
forked child inherits every input without pickling and writes its results into memory the parent
shares. Forking is only safe while no other thread runs (a child would inherit locks other threads
hold), so ``usable()`` also asks that this is the process's only thread; callers fall back to doing
everything here.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable

import numpy as np


def usable() -> bool:
    """Forking a helper is safe and worth it: Linux, two cores or more, and no other thread here."""
    return sys.platform.startswith("linux") and (os.cpu_count() or 1) >= 2 and threading.active_count() == 1


def shared_array(shape, dtype) -> np.ndarray:
    """An array in anonymous shared memory: what a forked child writes into it, the parent sees."""
    import mmap

    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    buf = mmap.mmap(-1, max(n, 1), flags=mmap.MAP_SHARED)
    return np.frombuffer(buf, dtype=dtype, count=int(np.prod(shape))).reshape(shape)


def child(run: Callable[[], object]) -> int:
    """Fork a process that runs ``run()`` and exits with its return value if that is an int (else 0), or
    70 when it raises: it never returns into the caller's code. Returns the child's pid."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        code = 70
        try:
            r = run()
            code = r if isinstance(r, int) else 0
        except BaseException:  # noqa: BLE001 - nothing may escape a forked child; its parent sees the status
            pass
        finally:
            os._exit(code)
    return pid


def side_by_side(here: Callable[[], None], there: Callable[[], None]) -> bool:
    """Run ``there`` in a forked child and ``here`` in this process at the same time; both are to write
    their results into shared memory (``shared_array``). Should the child fail in any way, ``there``
    runs here afterwards, so the work is always complete. Returns True when the child did its part.
    An exception in ``here`` kills the child and is raised."""
    pid = child(there)
    try:
        here()
    except BaseException:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        raise
    _, status = os.waitpid(pid, 0)
    if status != 0:
        there()
    return status == 0
