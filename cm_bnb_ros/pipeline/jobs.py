"""A window of events as a solver job (ROS-free, picklable).

:class:`WindowJob` is what the solver is handed -- by the worker pool
(:mod:`cm_bnb_ros.pipeline.pool`), ``cm-bnb estimate`` and ``cm-bnb render``: a window's
identity plus its events as plain numpy arrays (and :meth:`WindowJob.unsolved`, the
result of a window that gets no estimate). Its one constructor from a
:class:`~cm_bnb_ros.pipeline.windows.Window` is :meth:`WindowJob.from_window`, so every
front end gives a window the same span, the same relative times and the same events (the
cutter's subsampling, ``default_rng(seed + index)``, has already been applied).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cm_bnb_ros.core.result import Status, WindowResult

__all__ = ["WindowJob"]


@dataclass(frozen=True, eq=False)
class WindowJob:
    """One window to solve: its identity plus its events as numpy arrays.

    Attributes:
        index: the window's index (increasing in submission order).
        start_ns, end_ns: window span ``[start_ns, end_ns)`` in the events' clock, int ns
            (a partial window ends at its latest event + 1 ns, see :meth:`from_window`).
        frame_id: the events' frame.
        t: float64 (N,) seconds since ``start_ns``; x, y: (N,) integer pixel coordinates.
        n_total: events in the window before the cap (``>= N``); capped: whether the cap
            subsampled it.
        camera: the :class:`~cm_bnb_ros.core.model.camera.CameraModel` to solve it with, or None
            where the solver is given the camera otherwise (the pool's ``camera``).
        received_at: ``time.monotonic()`` when the window was complete, s (for the
            latency; 0: not measured).
        lost_packets, lost_ns: the window's loss (packets, and the time of its span they
            covered, int ns: :class:`~cm_bnb_ros.pipeline.windows.Window`).
    """

    index: int
    start_ns: int
    end_ns: int
    frame_id: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    n_total: int
    capped: bool = False
    camera: Any = None
    received_at: float = 0.0
    lost_packets: int = 0
    lost_ns: int = 0

    @property
    def n_events(self) -> int:
        """Events in the job (after the cap)."""
        return int(len(self.t))

    @property
    def stamp_ns(self) -> int:
        """The window's centre in the events' clock, ns (the stamp of its estimate)."""
        return self.start_ns + (self.end_ns - self.start_ns) // 2

    def unsolved(self, method: str, status: Status, error: str, *, seconds: float = 0.0,
                 init: tuple[float, float, float] | None = None,
                 worker_pid: int = 0) -> WindowResult:
        """The :class:`~cm_bnb_ros.core.result.WindowResult` of this window without an
        estimate (omega NaN): ``status`` :attr:`~cm_bnb_ros.core.result.Status.SKIPPED` or
        :attr:`~cm_bnb_ros.core.result.Status.ERROR`, ``error`` the reason (whitespace
        runs become one space), ``seconds`` the time spent on it."""
        n = self.n_events
        return WindowResult(index=self.index, start_ns=self.start_ns, end_ns=self.end_ns,
                            frame_id=self.frame_id, method=method, status=status, n_events=n,
                            n_total=max(int(self.n_total), n), seconds=seconds,
                            capped=bool(self.capped), error=" ".join(str(error).split()),
                            init=init, worker_pid=worker_pid, lost_packets=self.lost_packets,
                            lost_ns=self.lost_ns)

    @classmethod
    def from_window(cls, window: Any, camera: Any = None, received_at: float = 0.0) -> WindowJob:
        """The job of a :class:`~cm_bnb_ros.pipeline.windows.Window`.

        A window with the ``"partial"`` flag (the stream ended, or a new epoch began,
        before its slot did) ends at its latest event + 1 ns rather than at its slot's
        end; times stay relative to ``window.start_ns``. The window's loss comes along
        (``lost_ns`` at most the job's span).

        Args:
            window: the window (its events after the cap).
            camera: a :class:`~cm_bnb_ros.core.model.camera.CameraModel`, or None.
            received_at: ``time.monotonic()`` when the window was complete, s.
        """
        ev = window.events
        end = int(window.end_ns)
        if "partial" in window.flags and len(ev):
            end = min(end, int(ev.t.max()) + 1)
        return cls(index=int(window.index), start_ns=int(window.start_ns), end_ns=end,
                   frame_id=str(window.frame_id), t=np.ascontiguousarray(window.t_rel_s()),
                   x=np.ascontiguousarray(ev.x), y=np.ascontiguousarray(ev.y),
                   n_total=int(window.n_total), capped=bool(window.capped), camera=camera,
                   received_at=float(received_at), lost_packets=int(window.lost_packets),
                   lost_ns=min(int(window.lost_ns), end - int(window.start_ns)))
