"""Child processes for the tests and benchmarks that run the node, ``cm-bnb replay`` and
``cm-bnb record`` over DDS on loopback (used by test/node/test_node_*.py and bench/bench_node.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def ros_env(domain_offset: int = 0) -> dict:
    """This process's environment for DDS children: localhost discovery, a ROS domain id
    in 1..101 derived from the pid (plus ``domain_offset``) unless ROS_DOMAIN_ID is set,
    unbuffered output, the project's numba cache."""
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str((os.getpid() + domain_offset) % 101 + 1))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("CM_BNB_NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))
    return env


class Proc:
    """A child process with its output in a file (read on demand)."""

    #: start the child in a process group of its own (see :class:`GroupProc`)
    _new_session = False

    def __init__(self, args, env, log: Path, cwd: Path = REPO):
        self.log = log
        self._f = open(log, "wb")
        self.p = subprocess.Popen(args, env=env, stdout=self._f, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, cwd=cwd,
                                  start_new_session=self._new_session)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for(self, needle: str, timeout: float) -> None:
        """Wait until ``needle`` appears in the output; AssertionError if the process exits
        first or ``timeout`` seconds pass."""
        deadline = time.monotonic() + timeout
        while needle not in self.text():
            if self.p.poll() is not None:
                raise AssertionError(f"{self.log.name}: process exited ({self.p.returncode}) "
                                     f"before {needle!r}:\n{self.text()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.log.name}: no {needle!r} within {timeout} s:\n{self.text()}")
            time.sleep(0.05)

    def stop(self, timeout: float = 30.0, sig: int = signal.SIGINT) -> int:
        """Send ``sig`` and return the exit status; kill and raise AssertionError if it does
        not exit within ``timeout`` seconds."""
        if self.p.poll() is None:
            self._signal(sig)
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"{self.log.name}: did not stop on signal {sig} within {timeout} s:\n"
                                 f"{self.text()}") from None
        finally:
            self.kill()

    def kill(self) -> None:
        if self.p.poll() is None:
            self._signal(signal.SIGKILL)
            self.p.wait(5)
        if not self._f.closed:
            self._f.close()

    def _signal(self, sig: int) -> None:
        self.p.send_signal(sig)


class GroupProc(Proc):
    """A child in its own process group; :meth:`stop` and :meth:`kill` signal the whole
    group, as a terminal's Ctrl-C does (``ros2 run`` leaves forwarding SIGINT to the
    terminal)."""

    _new_session = True

    def _signal(self, sig: int) -> None:
        os.killpg(self.p.pid, sig)
