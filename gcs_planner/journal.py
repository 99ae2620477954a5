"""`fly`'s journal: DIR/fly.journal, one JSON record a line, appended while `fly` runs.

Every record has ``k`` (its kind) and ``u`` (host Unix seconds when it was written). A run begins with a
``run`` record (its fleet clock's zero ``u0`` in Unix seconds and its ``factor``); every fleet-clock time
``t`` in the records after it belongs to that run: Unix time = u0 + t / factor. A run that ended has an
``end`` record; a run without one was killed (or is still going). Kinds:

- ``run``: run, u0, factor, pid, resume (the run it goes on with, or null), vehicles, tolerance
- ``clock``: the mission clock's zero in Unix seconds (``start_unix``) and what set it (``by``)
- ``vclock``: a vehicle's clock (v): fleet time = its time_boot seconds + ``off``; ``rate``, ``windows``
- ``reboot``: a vehicle whose time_boot went back (v, tv_before, tv_after); its clock is measured again
- ``fix``: a position used (v, t, tv, x, y, z, s, gs, eas)
- ``set``: a vehicle's state field changed (v, f, val)
- ``cmd`` / ``ack``: a command sent (v, t, cmd, eas, tas, note, lat_ms) and its answer (v, cmd, result, code, late)
- ``wind``: a vehicle's wind estimate (v, w: [east, north] m/s)
- ``pred``: a new closest predicted pair (sep, pair)
- ``op``: an operator's action (action, v, by) and ``op_ack`` its outcome (action, v, result)
- ``end``: how the run ended (reason)

Written and flushed at once (a crash of the `fly` process loses nothing written), fsync'd by a thread of its own
at once after every command, answer and operator action and the clocks, and otherwise at least twice a second,
so that a crash of the machine loses at most its last second; :func:`read_journal` skips a torn last line.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from pathlib import Path

FSYNC_S = 1.0  # at most this long between a record's write and its fsync
# fsync'd at once: the records a resumed run cannot do without (the clock, what was sent and answered); the rest
# (fixes, state changes, decisions) within half a second: fewer disk flushes beside autopilots that write logs
SYNCED = frozenset({"run", "clock", "reboot", "cmd", "ack", "op", "op_sent", "op_ack", "end"})


def _plain(v):
    """JSON-ready: numpy scalars to floats, non-finite floats to None, tuples to lists."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        v = v.item()
    if isinstance(v, float):
        return round(v, 4) if math.isfinite(v) else None
    return v


class Journal:
    """Append-only JSON-lines file, safe to write from every follower thread."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.f = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed by close()
        self.lock = threading.Lock()
        self.dirty = False
        self.last_sync = time.monotonic()
        self.closed = False
        self._stop = threading.Event()
        self._now = threading.Event()
        self._syncer = threading.Thread(target=self._sync_loop, daemon=True, name="fly-journal")
        self._syncer.start()

    @staticmethod
    def _record(kind: str, fields: dict) -> tuple[dict, str]:
        rec = {"k": kind, "u": round(time.time(), 4), **_plain(fields)}
        return rec, json.dumps(rec, separators=(",", ":"), allow_nan=False) + "\n"

    def write(self, kind: str, **fields) -> dict:
        rec, line = self._record(kind, fields)
        with self.lock:
            if self.closed:
                return rec
            self.f.write(line)
            self.f.flush()  # in the operating system's hands: a crash of this process loses nothing written
            self.dirty = True
        if kind in SYNCED:
            self._now.set()  # fsync'd by the syncer thread at once, without holding up the writer
        return rec

    def _sync(self) -> None:
        with self.lock:
            if self.closed or not self.dirty:
                return
            self.dirty = False
            fd = self.f.fileno()
        os.fsync(fd)  # outside the lock: a follower writing meanwhile is not held up by the disk
        self.last_sync = time.monotonic()

    def _sync_loop(self) -> None:
        while not self._stop.is_set():
            self._now.wait(FSYNC_S / 2)
            self._now.clear()
            try:
                self._sync()
            except (OSError, ValueError):  # closed under it
                return

    def end(self, reason: str) -> None:
        """The run's ``end`` record, then the journal closed, under one lock: no follower's record can come
        after the end."""
        self.close(end_reason=reason)

    def close(self, end_reason: str | None = None) -> None:
        self._stop.set()
        self._now.set()
        with self.lock:
            if self.closed:
                return
            if end_reason is not None:
                self.f.write(self._record("end", {"reason": end_reason})[1])
            self.f.flush()
            os.fsync(self.f.fileno())
            self.f.close()
            self.closed = True


def read_journal(path: Path) -> list[dict]:
    """Every record of a journal, in order; a torn last line (a crash mid-write) is skipped, any other bad
    line is an error naming its line number."""
    recs = []
    lines = Path(path).read_text(encoding="utf-8").split("\n")
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            recs.append(json.loads(line))
        except ValueError as e:
            if i >= len(lines) - 1:  # the last line (the file ends without its newline): torn by a crash
                break
            raise ValueError(f"{path}:{i}: not a journal record ({e})") from None
    return recs


def runs_of(recs: list[dict]) -> list[list[dict]]:
    """The journal's records split into runs, each beginning with its ``run`` record."""
    runs: list[list[dict]] = []
    for r in recs:
        if r.get("k") == "run":
            runs.append([r])
        elif runs:
            runs[-1].append(r)
    return runs


def unfinished(recs: list[dict]) -> dict | None:
    """The last run's ``run`` record if that run has no ``end`` record (killed, or still going), else None."""
    runs = runs_of(recs)
    if not runs or any(r.get("k") == "end" for r in runs[-1]):
        return None
    return runs[-1][0]
