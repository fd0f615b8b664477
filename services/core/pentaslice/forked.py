"""Run one call in a forked child while this process goes on, and collect its result when it is needed.

The five-axis job's 3-axis baseline reads only the placed model, and nothing reads its result until
the report: in the CLI, which owns every core, it runs beside segmentation, slicing and paths. The
child is forked, so it inherits its inputs as they are (manifold3d objects do not pickle); only the
result, or the exception it raised, travels back (pickled). The child is a daemon, so a parent that
dies takes it along; a daemon may not fork in turn, so what it runs must use one process.
"""

from __future__ import annotations

import multiprocessing
import pickle
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Generic, TypeVar

T = TypeVar("T")


def _child(call: Callable[[], Any], conn: Connection) -> None:
    try:
        outcome: tuple[bool, Any] = (True, call())
    except BaseException as error:  # every failure must reach the parent, which raises it
        outcome = (False, error)
    try:
        conn.send(outcome)
    except (pickle.PicklingError, TypeError, AttributeError) as error:
        conn.send((False, RuntimeError(f"the forked stage's result could not be sent back: {error}")))
    finally:
        conn.close()


class Forked(Generic[T]):
    """A call running in a forked child: ``result()`` waits for it and returns or raises what it did."""

    def __init__(self, call: Callable[[], T]) -> None:
        context = multiprocessing.get_context("fork")
        self._receive, send = context.Pipe(duplex=False)
        self._process = context.Process(target=_child, args=(call, send), daemon=True)
        self._process.start()
        send.close()  # the child holds its own end: EOF here means it died without answering

    def result(self) -> T:
        try:
            ok, value = self._receive.recv()
        except EOFError:
            self._process.join()
            raise RuntimeError(f"a forked stage died without a result (exit code {self._process.exitcode})") from None
        finally:
            self._receive.close()
        self._process.join()
        if not ok:
            raise value
        result: T = value
        return result

    @property
    def exitcode(self) -> int | None:
        """The child's exit code once it ended (negative: the signal that ended it), else None."""
        return self._process.exitcode

    def cancel(self) -> None:
        """Stop the child if it still runs (the job failed elsewhere)."""
        if self._process.is_alive():
            self._process.terminate()
        self._process.join()
        self._receive.close()


def can_fork() -> bool:
    return "fork" in multiprocessing.get_all_start_methods()
