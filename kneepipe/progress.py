"""Live progress events from wherever a unit runs (this process or a pool worker).

A unit announces ``start`` and ``done``; a long stage announces what it is doing inside the unit
(``detail``: the register stage names the pose and bone it is fitting). In the process that runs
the study the events go to the listener that :func:`listen` installed (the ``kneepipe`` command's
progress display); in a pool worker they go through the queue that the pool's initializer handed
over (:func:`use_queue`) and the runner forwards them to the same listener. Without a listener
:func:`emit` does nothing, so the stages stay usable from a notebook.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

#: (kind, stage, subject, detail, time) with kind in start | detail | done
Event = tuple[str, str, str, str, float]

_listener: Callable[[Event], None] | None = None
_queue: Any = None


def listen(callback: Callable[[Event], None] | None) -> None:
    """Send this process's events to ``callback`` (None: stop).

    Parameters
    ----------
    callback : callable or None
        Called with each :data:`Event` ``(kind, stage, subject, detail, time)``.
    """
    global _listener
    _listener = callback


def use_queue(queue: Any) -> None:
    """In a pool worker: send events to ``queue`` (a multiprocessing queue).

    Parameters
    ----------
    queue : multiprocessing queue
        The queue the runner forwards to its listener.
    """
    global _queue
    _queue = queue


def emit(kind: str, stage: str, subject: str, detail: str = "") -> None:
    """Announce an event; never raises (progress must not break a run).

    Parameters
    ----------
    kind : str
        ``"start"``, ``"detail"`` or ``"done"``.
    stage : str
        Stage name.
    subject : str
        Subject id.
    detail : str
        What the unit is doing, e.g. ``"EOS_0 femur"``.
    """
    event: Event = (kind, stage, subject, detail, time.time())
    with contextlib.suppress(Exception):
        if _queue is not None:
            _queue.put_nowait(event)
        elif _listener is not None:
            _listener(event)
