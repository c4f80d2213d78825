"""Ctrl-C that cannot be lost: a flag the ``kneepipe`` command sets, and checkpoints that act on it.

Python turns SIGINT into KeyboardInterrupt wherever the main thread happens to be; inside a
library's ``__del__`` it is printed and dropped ("Exception ignored"), and the run would go on.
The command's SIGINT handler therefore also sets :data:`INTERRUPTED`, and long loops call
:func:`checkpoint` (the runner after every unit, the register stage before every bone).
"""

from __future__ import annotations

import threading

INTERRUPTED = threading.Event()


def checkpoint() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed (and perhaps swallowed) since the start."""
    if INTERRUPTED.is_set():
        raise KeyboardInterrupt
