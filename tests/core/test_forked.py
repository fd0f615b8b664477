"""A call in a forked child: its result, its exception and its cancellation come back to the parent."""

from __future__ import annotations

import os
import signal
import time

import pytest

from pentaslice.forked import Forked, can_fork
from pentaslice_contracts import MeshError

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs fork")


def test_the_result_comes_back_from_another_process() -> None:
    parent = os.getpid()
    child = Forked(lambda: (os.getpid(), [1.5, 2.5]))
    pid, payload = child.result()
    assert pid != parent and payload == [1.5, 2.5]


def test_an_error_in_the_child_is_raised_in_the_parent_as_it_was() -> None:
    def fails() -> None:
        raise MeshError("component 2 would hit the table")

    with pytest.raises(MeshError, match="component 2 would hit the table"):
        Forked(fails).result()


def test_a_child_that_dies_without_answering_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="died without a result"):
        Forked(lambda: os._exit(3)).result()


def test_cancel_stops_a_running_child() -> None:
    child = Forked(lambda: time.sleep(600))
    child.cancel()
    assert child.exitcode == -signal.SIGTERM
