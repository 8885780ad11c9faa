"""The status box: a seqlock latest-value buffer in shared memory, read from another process."""

from __future__ import annotations

import multiprocessing

import numpy as np
import pytest

from workstation.status import StatusBox, status_fields


def _read_in_child(name: str, nq: int, queue) -> None:
    box = StatusBox(nq, name=name)
    s = box.read()
    queue.put((s.ticks, s.q.tolist(), s.gain("com.kp")))
    box.close()


def test_nothing_is_read_before_the_first_publish():
    box = StatusBox(5, create=True)
    try:
        assert box.read() is None
    finally:
        box.close()


def test_fields_round_trip_by_name():
    box = StatusBox(5, create=True)
    try:
        box.view("ticks")[0] = 42
        box.view("q")[:] = np.arange(20)
        box.view("qpos_true")[:] = [1, 2, 3, 4, 5]
        box.view("gains")[0] = 180.0
        box.publish()
        s = box.read()
        assert s.ticks == 42.0 and isinstance(s.ticks, float)
        assert s.q.tolist() == list(range(20)) and s.qpos_true.tolist() == [1, 2, 3, 4, 5]
        assert s.gain("com.kp") == 180.0
        box.view("ticks")[0] = 43  # staged, not published: the reader keeps the published copy
        assert box.read().ticks == 42.0
        with pytest.raises(AttributeError):
            _ = s.no_such_field
    finally:
        box.close()


def test_a_copy_taken_while_writing_is_not_returned():
    box = StatusBox(0, create=True)
    try:
        box.publish()
        box._block[0] += 1.0  # a writer stopped half way: the sequence number is odd
        assert box.read(timeout_s=0.01) is None
        box._block[0] += 1.0
        assert box.read() is not None
    finally:
        box.close()


def test_another_process_reads_what_was_published():
    box = StatusBox(3, create=True)
    try:
        box.view("ticks")[0] = 7
        box.view("q")[:] = np.linspace(0, 1, 20)
        box.view("gains")[0] = 99.0
        box.publish()
        context = multiprocessing.get_context("spawn")
        queue = context.Queue()
        child = context.Process(target=_read_in_child, args=(box.name, 3, queue))
        child.start()
        ticks, q, kp = queue.get(timeout=30)
        child.join(10)
        assert child.exitcode == 0
        assert ticks == 7.0 and q == pytest.approx(np.linspace(0, 1, 20).tolist()) and kp == 99.0
    finally:
        box.close()


def test_every_field_has_a_unique_name_and_a_description():
    fields = status_fields(7)
    assert len({f.name for f in fields}) == len(fields)
    assert all(f.doc and f.size >= 0 for f in fields)
