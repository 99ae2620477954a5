"""`fly`'s journal: records in order, a torn last line skipped, and the ``end`` record always the last one
even while follower threads keep writing."""

from __future__ import annotations

import threading

import pytest

from gcs_planner.journal import Journal, read_journal, runs_of, unfinished


def test_records_read_back_in_order_and_a_torn_last_line_is_skipped(tmp_path):
    p = tmp_path / "fly.journal"
    j = Journal(p)
    j.write("run", run=1, u0=1.0, factor=1.0, pid=1, resume=None, vehicles={}, tolerance=0.5)
    j.write("fix", v="a", t=1.0, x=float("nan"), s=2.123456)
    assert unfinished(read_journal(p))["run"] == 1  # no end yet: a killed (or running) run
    j.end("done")
    recs = read_journal(p)
    assert [r["k"] for r in recs] == ["run", "fix", "end"]
    assert recs[1]["x"] is None and recs[1]["s"] == 2.1235
    assert unfinished(recs) is None and len(runs_of(recs)) == 1
    assert j.write("fix", v="a") == {"k": "fix", "u": pytest.approx(recs[-1]["u"], abs=60), "v": "a"}
    assert [r["k"] for r in read_journal(p)] == ["run", "fix", "end"]  # nothing written after the end
    with open(p, "a") as f:
        f.write('{"k":"fix","u":1')  # torn by a crash mid-write
    assert [r["k"] for r in read_journal(p)] == ["run", "fix", "end"]
    with open(p, "a") as f:
        f.write('\n{"k":"fix"}\n')  # a bad line that is not the last: an error naming it
    with pytest.raises(ValueError, match=r"fly\.journal:4: not a journal record"):
        read_journal(p)


def test_the_end_record_is_last_while_followers_keep_writing(tmp_path):
    """Two threads write fixes as fast as they can while the run ends: many times, never a record after the
    end (a follower thread still running when a signal ends the run must not write past it)."""
    for i in range(200):
        p = tmp_path / f"{i}.journal"
        j = Journal(p)
        j.write("run", run=1)
        go = threading.Event()

        def follower(v, j=j, go=go):
            go.set()
            while not j.closed:
                j.write("fix", v=v, t=0.0)

        ts = [threading.Thread(target=follower, args=(v,)) for v in "ab"]
        for t in ts:
            t.start()
        go.wait()
        j.end("interrupted (SIGINT)")
        for t in ts:
            t.join()
        recs = read_journal(p)
        assert recs[-1]["k"] == "end" and recs[-1]["reason"] == "interrupted (SIGINT)", (i, recs[-3:])
        assert sum(r["k"] == "end" for r in recs) == 1
