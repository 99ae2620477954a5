"""Two cores for one computation: half of it in a forked child, writing into shared memory.

Planning runs in one Python process, and most of its work holds the GIL, so threads do not help; a
forked child inherits every input without pickling and writes its results into memory the parent
shares. Forking is only safe while no other thread runs (a child would inherit locks other threads
hold), so ``usable()`` also asks that this is the process's only thread; callers fall back to doing
everything here.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable

import numpy as np


def usable() -> bool:
    """Forking a helper is safe and worth it: Linux, two cores or more, and no other thread here."""
    return sys.platform.startswith("linux") and (os.cpu_count() or 1) >= 2 and threading.active_count() == 1


LOW_PRIORITY_NICE = 19  # the niceness of low_priority's thread


def low_priority(fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` made to run in a thread of its own at the lowest priority (Linux gives each thread its own
    niceness, so this process's other threads keep theirs), joined before the call returns, its result
    returned and its exception raised: for what this process does beside a forked child it waits for
    (search.while_the_network_is_built: making the trees' pages while a network is built), so that the
    child and its helpers keep the cores and this work takes the time they leave. On a 12-aircraft network
    of 1000 lines the build runs in two processes at times, beside this one; with its pages made at this
    priority, plans of ``bench_scale.py --goals``'s 12 x 1000 took 2.90 s against 3.01 s (medians of 6,
    interleaved). Where a thread's priority cannot be set, ``fn`` just runs in it."""
    def run() -> object:
        got: list = []

        def body() -> None:
            with contextlib.suppress(OSError, AttributeError):
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), LOW_PRIORITY_NICE)
            try:
                got.append((True, fn()))
            except BaseException as e:  # noqa: BLE001 - raised in the caller's thread below
                got.append((False, e))

        t = threading.Thread(target=body, name="gcs-planner-low-priority", daemon=True)
        t.start()
        t.join()
        ok, value = got[0]
        if not ok:
            raise value
        return value
    return run


MADV_POPULATE_WRITE = 23  # Linux 5.14+: map (and zero) every page of a range in one call, ready for writing
_reserved: list = []  # [mmap, next free offset] while reserve()'s memory is being handed out


def populate(buf) -> bool:
    """Map every page of the shared mapping ``buf`` (an mmap) into this process now, in one system call,
    instead of one page fault per 4 KiB page as it is first written; False where the kernel cannot."""
    try:
        buf.madvise(MADV_POPULATE_WRITE)
    except (OSError, ValueError, AttributeError):
        return False
    return True


RESERVE_MAX_SHARE = 0.25  # reserve() makes no more than this share of the memory available at the time


def available_memory() -> int | None:
    """Bytes of physical memory available now (None where the system does not say)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def give_back_freed_memory() -> bool:
    """Return the memory this process's allocator keeps from what was freed (glibc's malloc_trim): numpy's
    arrays under 32 MB come from the heap, which keeps their pages once they are freed. coordinate.py
    calls it between networks: a fallback's earlier networks otherwise left 100-170 MB in the planning
    process under the next one's trees. False where there is no glibc."""
    import ctypes

    try:  # glibc's name on Linux (ctypes.util.find_library would run ldconfig to find it)
        return bool(ctypes.CDLL("libc.so.6").malloc_trim(0))
    except (OSError, AttributeError):
        return False


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
HEAP_MMAP_THRESHOLD = 32 << 20  # glibc's largest: arrays up to 32 MB from the heap
HEAP_TRIM_THRESHOLD = (1 << 31) - 1  # freed memory at the heap's top kept up to 2 GB


def keep_freed_memory() -> bool:
    """Let this process's allocator keep the pages of what is freed, for the next arrays (glibc's mallopt):
    every array up to 32 MB from the heap, and the heap's top not given back. A process that makes many
    short-lived arrays of a few MB then faults in fresh pages once, not once per array: on this machine a
    fresh page's first write costs 0.46 ms a MB (arrays.small_pages). For a child that ends when its work
    is done (beside's ``keep_freed``: the network's build), whose memory goes with it; the planning process
    itself keeps glibc's default. False where there is no glibc."""
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(M_MMAP_THRESHOLD, HEAP_MMAP_THRESHOLD)) and bool(
            libc.mallopt(M_TRIM_THRESHOLD, HEAP_TRIM_THRESHOLD))
    except (OSError, AttributeError):
        return False


def reserve(nbytes: int) -> bool:
    """Shared memory for the next shared_array calls, its pages made now (populate): for a process that has
    a core idle now and large shared arrays to fill later (coordinate.py: during the network build, for
    the trees). The pages a forked child maps later are then there already; the arrays handed out are
    zero, like any new shared_array. Replaces an earlier reserve; release_reserve ends it. Nothing is
    reserved (False) when ``nbytes`` is more than RESERVE_MAX_SHARE of the memory available now: made
    early, the pages would add to what the network's build needs at the same time."""
    import mmap

    release_reserve()
    free = available_memory()
    if free is not None and nbytes > RESERVE_MAX_SHARE * free:
        return False
    buf = mmap.mmap(-1, max(int(nbytes), 1), flags=mmap.MAP_SHARED)
    if not populate(buf):
        import numpy as np

        np.frombuffer(buf, np.uint8)[::mmap.PAGESIZE] = 0  # touched page by page instead
    _reserved[:] = [buf, 0]
    return True


def release_reserve() -> None:
    """Stop handing out reserved memory; its pages no array took are given back now."""
    if not _reserved:
        return
    import mmap

    buf, used = _reserved
    _reserved.clear()
    start = -(-used // mmap.PAGESIZE) * mmap.PAGESIZE
    if start < len(buf):
        try:
            buf.madvise(mmap.MADV_REMOVE, start, len(buf) - start)
        except (OSError, ValueError):
            pass


def shared_array(shape, dtype) -> np.ndarray:
    """An array in anonymous shared memory: what a forked child writes into it, the parent sees. Taken from
    reserve()'s memory while it has room (the mapping lives as long as any array in it)."""
    import mmap

    import numpy as np

    count = int(np.prod(shape))
    n = count * np.dtype(dtype).itemsize
    if _reserved:
        buf, used = _reserved
        at = -(-used // 64) * 64
        if at + n <= len(buf):
            _reserved[1] = at + n
            return np.frombuffer(buf, dtype=dtype, count=count, offset=at).reshape(shape)
    buf = mmap.mmap(-1, max(n, 1), flags=mmap.MAP_SHARED)
    return np.frombuffer(buf, dtype=dtype, count=count).reshape(shape)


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


def beside(there: Callable[[], object], here: Callable[[], object], result_bytes: int = 0,
           keep_freed: bool = False) -> object:
    """``there()`` computed in a forked child while ``here()`` runs in this process; returns there's result.

    The result comes back by memory, not through a pipe: the child pickles it (protocol 5) with every
    large array's bytes out of band, writes those into a memfd made before the fork, and sends only the
    small pickle; this process maps the memfd privately (copy-on-write) and unpickles the arrays onto
    that mapping without copying them. ``result_bytes``: what the result's arrays are expected to take;
    once ``here()`` is done, this process makes that much of the memfd's pages while the child still
    works (_make_result_pages), so that the child's writes are copies only (a network of 1000 lines:
    200 MB, 0.38 s written into new pages against 0.05 s into made ones). If the child fails in any way
    (``there`` raises, a crash, a result that cannot be pickled), ``there()`` runs here afterwards, so
    that a real error is raised in this process with its own traceback. An exception in ``here`` kills the
    child and is raised. ``keep_freed``: the child's allocator keeps what it frees (keep_freed_memory; its
    memory goes with it; not this process's when there() runs here). Fork only when ``usable()``.
    """
    fd = os.memfd_create("gcs-planner-result")
    if result_bytes > 0:
        os.ftruncate(fd, int(result_bytes))
    head_r, head_w = os.pipe()

    def run() -> int:
        os.close(head_r)
        if keep_freed:
            keep_freed_memory()
        _send_result(there(), fd, head_w)
        return 0

    try:
        pid = child(run)
    except BaseException:
        for f in (fd, head_r, head_w):
            os.close(f)
        raise
    os.close(head_w)
    try:
        here()
        if result_bytes > 0:
            _make_result_pages(fd, head_r, int(result_bytes))
        with os.fdopen(head_r, "rb") as f:
            head_r = -1
            head = f.read()
        _, status = os.waitpid(pid, 0)
    except BaseException:  # here() failed, or an interrupt while waiting: no child is left behind
        with contextlib.suppress(ProcessLookupError, ChildProcessError):
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        for f in (head_r, fd):
            if f >= 0:
                os.close(f)
        raise
    try:
        if status == 0 and head:
            return _receive_result(head, fd)
    except Exception:  # noqa: BLE001 - a result that does not come back whole is computed here instead
        pass
    finally:
        os.close(fd)
    return there()


def _make_result_pages(fd: int, head_r: int, nbytes: int) -> None:
    """The first ``nbytes`` of the result memfd's pages made now, unless the child has sent its result
    already (``head_r`` readable). The memfd is ``nbytes`` long from before the fork (beside), the child
    only lengthens it, and this process cuts it to the result's size once the child is done
    (_receive_result), so pages made beyond the result are given back."""
    import mmap
    import select

    if select.select([head_r], [], [], 0)[0]:
        return
    try:  # the file is that long from before the fork, and the child only ever lengthens it
        mm = mmap.mmap(fd, nbytes, flags=mmap.MAP_SHARED)
    except (OSError, ValueError):
        return
    try:
        populate(mm)
    finally:
        mm.close()


_RESULT_ALIGN = 64
_WRITE_CHUNK = 1 << 26


def _send_result(result: object, fd: int, head_w: int) -> None:
    import pickle

    buffers: list[pickle.PickleBuffer] = []
    body = pickle.dumps(result, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    layout, off = [], 0
    for r in raws:
        layout.append((off, r.nbytes))
        off += -(-r.nbytes // _RESULT_ALIGN) * _RESULT_ALIGN
    if os.fstat(fd).st_size < max(off, 1):  # never shorter: its parent may be making its pages (beside)
        os.ftruncate(fd, max(off, 1))
    for (o, n), r in zip(layout, raws, strict=True):  # pwrite: the kernel fills the pages, no faults here
        done = 0
        while done < n:
            done += os.pwrite(fd, r[done:done + _WRITE_CHUNK], o + done)
    head = pickle.dumps((body, layout, off), protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(head)
    while view:
        view = view[os.write(head_w, view):]
    os.close(head_w)


def _receive_result(head: bytes, fd: int) -> object:
    import mmap
    import pickle

    body, layout, size = pickle.loads(head)
    have = os.fstat(fd).st_size
    if have < size:
        raise ValueError("result memory is short")
    if have > max(size, 1):  # pages made for a larger result than came (beside's result_bytes) given back
        os.ftruncate(fd, max(size, 1))
    mm = mmap.mmap(fd, max(size, 1), flags=mmap.MAP_PRIVATE)
    view = memoryview(mm)
    return pickle.loads(body, buffers=[view[o:o + n] for o, n in layout])
