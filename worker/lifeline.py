"""Processes that die with their parent: Linux's ``PR_SET_PDEATHSIG``, a no-op elsewhere.

``selfsample serve`` starts a redis-server and ``rq worker`` processes, each in
a session of its own (so a Ctrl-C in the terminal reaches only ``serve``,
which stops them in order). A ``serve`` killed with SIGKILL runs no clean-up,
and its children used to live on: a Redis holding the data folder and
workers taking jobs for a service nobody runs. With a lifeline the kernel
signals each child the moment its parent dies:

* ``serve``'s children get it from :func:`preexec` (a ``preexec_fn``, run in
  the child between fork and exec; the request survives the exec);
* a worker started by ``serve`` passes it on to each job process it spawns
  (:func:`pass_on`, :func:`hold_from_environment`, wired in
  :class:`worker.rqworker.Worker`), so a job does not train on for a dead worker.

Workers deployed on their own (compose, systemd) get no lifeline: there a
job process that outlives its worker steps aside by itself when a newer
attempt takes its job over.

The kernel sends the signal when the *thread* that started the child ends,
so children must be started from a thread that lives as long as the parent
(``serve`` starts and restarts them from its main thread). A parent that dies
before the child has asked is caught by comparing ``getppid()`` afterwards.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_ENV = "SELFSAMPLE_LIFELINE_PARENT"
"""Set in a process's environment: the pid of the parent whose death should end its job processes."""


def _load_prctl() -> Callable[..., int] | None:
    """libc's prctl, looked up once in the parent: a preexec_fn should not open libraries."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()


def available() -> bool:
    """Whether this platform can tie a child's life to its parent's."""
    return _PRCTL is not None


def die_with_parent(parent_pid: int, sig: int = signal.SIGKILL) -> None:
    """Have the kernel send ``sig`` to this process when its parent dies; exit now if the
    parent (``parent_pid``) is already gone. A no-op where prctl is unavailable."""
    if _PRCTL is None:
        return
    _PRCTL(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if os.getppid() != parent_pid:  # it died before we asked: nobody will send the signal
        os._exit(1)


def preexec(sig: int = signal.SIGKILL) -> Callable[[], None] | None:
    """A ``preexec_fn`` for :class:`subprocess.Popen` tying the child to this process
    (None off Linux: nothing to run between fork and exec)."""
    if _PRCTL is None:
        return None
    parent = os.getpid()
    return lambda: die_with_parent(parent, sig)


def pass_on() -> None:
    """In a process that holds a lifeline: name this process as the parent its
    job processes must not outlive (they read it with :func:`hold_from_environment`)."""
    if PARENT_ENV in os.environ:
        os.environ[PARENT_ENV] = str(os.getpid())


def hold_from_environment() -> None:
    """In a job process: die with the parent named by :func:`pass_on`, if any (SIGKILL:
    a job process has nothing to save that its checkpoint does not hold)."""
    parent = os.environ.get(PARENT_ENV, "")
    if parent.isdigit():
        die_with_parent(int(parent), signal.SIGKILL)
