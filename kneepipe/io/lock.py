"""One writer per study: an OS-level lock on the output folder, and workers that die with it.

Study lock (:func:`study_lock`)
    Every command that writes into a study's output folder holds an exclusive ``flock`` on
    ``<output>/.kneepipe/lock`` for the whole run. A second run on the same study refuses at
    once (:class:`StudyLocked`, exit code 4) and names the holder (pid, host, start time,
    command) from the lock file's content. The kernel releases the lock when the holder exits in
    any way (normal end, exception, Ctrl-C, kill -9), so a stale lock of a dead process cannot
    exist: the next run takes it over and rewrites the holder record. Worker processes forked by
    the holder inherit the lock, so a run killed with -9 whose workers were still alive keeps the
    study locked until they are gone (they exit within a second, below).

    Network file systems: on Linux, ``flock`` on NFS is carried out as a POSIX byte-range lock by
    the NFS lock manager (NFSv4: in the protocol; NFSv3: ``lockd``), so two machines sharing an
    output folder exclude each other; mounts with ``nolock`` or ``local_lock=all`` make the lock
    local to one machine (then run one study from one machine). Where ``fcntl`` is missing
    (Windows) no lock is taken and a warning says so.

Workers (:func:`die_with_parent`)
    The process-pool initializer: on Linux the kernel sends SIGKILL to a worker when its parent
    dies (``prctl(PR_SET_PDEATHSIG)``); everywhere a daemon thread also checks once a second that
    the parent is still the same process and exits the worker if not. So a worker never goes on
    writing after its ``kneepipe run`` was killed; and every output file is written atomically, so
    what a worker had written is either complete or absent.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

from ..errors import KneepipeError
from ..log import get_logger

log = get_logger("run")

LOCK_NAME = "lock"
#: Seconds between the workers' checks that their parent is alive.
PARENT_POLL_S = 1.0


class StudyLocked(KneepipeError):
    """Another kneepipe run holds the study's output folder (exit code 4)."""

    exit_code = 4


def lock_path(output: Path) -> Path:
    """The lock file of a study (``<output>/.kneepipe/lock``).

    Parameters
    ----------
    output : Path
        The study's output folder.

    Returns
    -------
    Path
        ``<output>/.kneepipe/lock``.
    """
    return Path(output) / ".kneepipe" / LOCK_NAME


def _holder_text() -> str:
    return json.dumps(
        {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            "command": " ".join(sys.argv),
        }
    )


def _holder_words(text: str) -> str:
    try:
        h = json.loads(text)
        return (
            f"pid {h['pid']} on {h['host']}, started {h['started']} "
            f"(`{h.get('command', '?')}`)"
        )
    except (ValueError, KeyError, TypeError):
        return "another process (no holder record)"


@contextlib.contextmanager
def study_lock(output: Path) -> Iterator[Path]:
    """Hold the study lock of ``output`` for the duration of the block (module docstring).

    Parameters
    ----------
    output : Path
        The study's output folder.

    Yields
    ------
    Path
        The lock file (it holds the pid, host, start time and command of this run).

    Raises
    ------
    StudyLocked
        Another live process holds it.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        log.warning("no file locking on this platform: do not run one study twice at once")
        yield lock_path(output)
        return
    path = lock_path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode("utf-8", "replace")
            raise StudyLocked(
                f"{Path(output)}: the study is being run by {_holder_words(holder)}; wait for it "
                "to finish or stop it (its lock is released when it exits)"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, _holder_text().encode(), 0)
        try:
            yield path
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def die_with_parent() -> None:
    """Process-pool initializer: end this worker when its parent process dies."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError, TypeError):
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="kneepipe-parent-watch", daemon=True).start()
