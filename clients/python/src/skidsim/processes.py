"""The one supervisor of processes on the Python side, for :class:`skidsim.launch.LocalRun` and the
campaign's cases: each command runs behind a small guard that leads a process group of its own
(the command, and whatever it starts, stay in it), so that one ``killpg`` ends it all, and that
kills the group when the process that started it is gone (its stdin closes: a Dask worker lost
mid-case, a campaign runner or a test killed by SIGKILL). No child outlives its starter.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Dict, List, Mapping, Optional

__all__ = ["ProcessGroups"]

#: Run as ``python -c`` between the starter and its command: exits as the command did, passes
#: SIGINT and SIGTERM on to it (a graceful stop), and kills the group once its stdin closes.
_GUARD = """
import os, resource, signal, subprocess, sys, threading
child = None
def forward(signum, _frame):
    if child is not None:
        child.send_signal(signum)
signal.signal(signal.SIGINT, forward)
signal.signal(signal.SIGTERM, forward)
def orphaned():
    while os.read(0, 65536):
        pass
    os.killpg(0, signal.SIGKILL)
threading.Thread(target=orphaned, daemon=True).start()
child = subprocess.Popen(sys.argv[1:], stdin=subprocess.DEVNULL)
rc = child.wait()
if rc < 0:
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    signal.signal(-rc, signal.SIG_DFL)
    os.kill(os.getpid(), -rc)
os._exit(rc)
"""


class ProcessGroups:
    """The live guarded processes, each the leader of its own process group; :meth:`kill_all`
    ends every one and refuses new ones (Ctrl-C, an error)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._procs: Dict[int, subprocess.Popen[bytes]] = {}
        self._stopping = False

    def start(self, cmd: List[str], log: Path,
              env: Optional[Mapping[str, str]] = None) -> Optional[subprocess.Popen[bytes]]:
        """Starts ``cmd`` behind its guard, its output (both streams) to ``log``; None once
        :meth:`kill_all` was called. The process returned is the guard: its pid is the group's,
        its exit code the command's."""
        with self._lock:
            if self._stopping:
                return None
            with open(log, "wb") as f:
                # stdin: the pipe whose end tells the guard that this process is gone
                proc = subprocess.Popen([sys.executable, "-I", "-S", "-c", _GUARD, *cmd],
                                        stdin=subprocess.PIPE, stdout=f, stderr=subprocess.STDOUT,
                                        env=None if env is None else dict(env),
                                        start_new_session=True)
            self._procs[proc.pid] = proc
            return proc

    def done(self, proc: subprocess.Popen[bytes]) -> None:
        """Forgets an ended process; its guard then kills whatever is left of its group."""
        with self._lock:
            self._procs.pop(proc.pid, None)
        if proc.stdin is not None:
            proc.stdin.close()

    @staticmethod
    def wait(proc: subprocess.Popen[bytes], timeout: float) -> bool:
        """Waits up to ``timeout`` s for the process to exit; whether it did. Woken by the exit
        itself (a pidfd, on Linux), where ``Popen.wait(timeout)`` polls at up to 50 ms, which
        would add about 25 ms to every case of a campaign."""
        if proc.poll() is not None:
            return True
        try:
            fd = os.pidfd_open(proc.pid)
        except (AttributeError, OSError):  # not Linux 5.3+: Popen's own polling
            try:
                proc.wait(timeout=timeout)
                return True
            except subprocess.TimeoutExpired:
                return False
        try:
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            exited = bool(poller.poll(max(0.0, timeout) * 1000.0))
        finally:
            os.close(fd)
        if exited:
            proc.wait()  # reaps it: its pidfd said it exited
        return exited

    @staticmethod
    def kill(proc: subprocess.Popen[bytes]) -> None:
        """SIGKILL to the whole group."""
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def stop(self, proc: subprocess.Popen[bytes], grace: float) -> None:
        """Stops the command gracefully (SIGINT), then, after ``grace`` s or once it exited,
        kills whatever is left of its group."""
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
        self.kill(proc)
        proc.wait()
        self.done(proc)

    def kill_all(self) -> None:
        """Kills every group and refuses new ones."""
        with self._lock:
            self._stopping = True
            procs = list(self._procs.values())
        for p in procs:
            self.kill(p)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass  # SIGKILLed: it can only be a zombie of an unkillable (D-state) process
