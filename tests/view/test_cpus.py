"""The view keeps off the loop's CPU: ``--avoid-cpus`` parsing, and the move on a run's HELLO (view/cpus.py)."""

from __future__ import annotations

import os
import socket

import pytest

from pneuservo.params import ParameterError
from pneuservo.rt.feed import loop_cpus
from pneuservo.view.cpus import CpuKeeper, parse_avoid

ALLOWED = sorted(os.sched_getaffinity(0))
needs_two = pytest.mark.skipif(len(ALLOWED) < 2, reason="needs two CPUs")


def test_parse_avoid_words_and_lists():
    assert parse_avoid("auto") == "auto" and parse_avoid(" None ") == "none"
    if len(ALLOWED) > 1:
        assert parse_avoid(str(ALLOWED[-1])) == frozenset({ALLOWED[-1]})


@pytest.mark.parametrize("text", ["", "x", "1;2", "99999", ",".join(str(c) for c in ALLOWED)])
def test_parse_avoid_refuses_in_one_line(text):
    with pytest.raises(ParameterError) as info:
        parse_avoid(text)
    assert "--avoid-cpus" in str(info.value) and "\n" not in str(info.value)


def test_loop_cpus_of_this_process():
    assert loop_cpus(os.getpid()) == ALLOWED
    assert loop_cpus("not a pid") is None


def _restore_affinity() -> None:
    """Every thread of this process back on all its CPUs (a test moved them)."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), ALLOWED)
        except OSError:
            pass


@needs_two
def test_hello_of_a_pinned_loop_moves_every_thread_off_its_cpu():
    said = []
    keeper = CpuKeeper("auto", lambda level, text: said.append(text))
    loop = ALLOWED[-1]
    try:
        keeper.hello({"host": socket.gethostname(), "title": "t", "loop_cpus": ALLOWED})  # not pinned: no move
        assert os.sched_getaffinity(0) == set(ALLOWED) and not said
        keeper.hello({"host": "another-machine", "loop_cpus": [loop]})  # another machine's loop: no move
        assert os.sched_getaffinity(0) == set(ALLOWED)
        keeper.hello({"host": socket.gethostname(), "title": "t", "loop_cpus": [loop]})
        for tid in os.listdir("/proc/self/task"):
            assert loop not in os.sched_getaffinity(int(tid))
        assert keeper.avoided == {loop} and f"keeping off CPU {loop}" in said[0]
        keeper.hello({"host": socket.gethostname(), "title": "t", "loop_cpus": ALLOWED})  # sticky
        assert loop not in os.sched_getaffinity(0)
    finally:
        _restore_affinity()


@needs_two
def test_none_never_moves():
    keeper = CpuKeeper("none", lambda level, text: None)
    keeper.hello({"host": socket.gethostname(), "loop_cpus": [ALLOWED[-1]]})
    assert os.sched_getaffinity(0) == set(ALLOWED)


@needs_two
def test_two_pinned_loops_keep_the_view_off_both():
    # each loop's HELLO once a second must not move the view onto the other loop's CPU
    said = []
    keeper = CpuKeeper("auto", lambda level, text: said.append(text))
    here = socket.gethostname()
    try:
        if len(ALLOWED) >= 3:
            a, b = ALLOWED[-1], ALLOWED[-2]
            for _ in range(3):
                keeper.hello({"host": here, "title": "A", "loop_cpus": [a]}, nonce=1)
                keeper.hello({"host": here, "title": "B", "loop_cpus": [b]}, nonce=2)
            assert keeper.avoided == {a, b} and a not in os.sched_getaffinity(0) and b not in os.sched_getaffinity(0)
        else:  # two CPUs, loops on both: the view keeps off the first and is not moved to and fro
            a, b = ALLOWED
            keeper.hello({"host": here, "title": "A", "loop_cpus": [a]}, nonce=1)
            first = keeper.avoided
            for _ in range(3):
                keeper.hello({"host": here, "title": "B", "loop_cpus": [b]}, nonce=2)
                keeper.hello({"host": here, "title": "A", "loop_cpus": [a]}, nonce=1)
            assert len(said) <= 2 and keeper.avoided in (first, frozenset({b}))
    finally:
        _restore_affinity()
