"""Plain containers for decoded camera events and trigger pulses (ROS-free).

:class:`Events` holds ``N`` change-detection (CD) events as four parallel, contiguous
arrays; :class:`Triggers` holds ``M`` external-trigger pulses. Both are frozen
dataclasses (the fields cannot be rebound; the arrays themselves are ordinary numpy
arrays and are not copied on construction).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from cm_bnb_ros.errors import InputError

__all__ = ["Events", "Triggers", "validate_events"]

_X_DTYPE = np.dtype(np.uint16)
_Y_DTYPE = np.dtype(np.uint16)
_T_DTYPE = np.dtype(np.int64)
_P_DTYPE = np.dtype(np.int8)


def _check_field(name: str, arr: Any, dtype: np.dtype) -> None:
    if not isinstance(arr, np.ndarray):
        raise InputError(f"Events.{name} must be a numpy array, got {type(arr).__name__}; "
                         f"build Events with Events.from_arrays() to convert")
    if arr.dtype != dtype:
        raise InputError(f"Events.{name} must have dtype {dtype}, got {arr.dtype}; "
                         f"build Events with Events.from_arrays() to convert")
    if arr.ndim != 1:
        raise InputError(f"Events.{name} must be 1-D, got shape {arr.shape}")


def _to_int_array(name: str, values: Any, dtype: np.dtype, lo: int, hi: int) -> np.ndarray:
    """Convert ``values`` to a contiguous 1-D ``dtype`` array, checking the range [lo, hi]."""
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise InputError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.dtype == dtype:
        return np.ascontiguousarray(arr)
    if arr.dtype == np.bool_:
        return np.ascontiguousarray(arr, dtype=dtype)
    if not np.issubdtype(arr.dtype, np.integer):
        if arr.size and not np.all(np.isfinite(arr)):
            raise InputError(f"{name} contains NaN or infinite values")
        rounded = np.rint(arr)
        if arr.size and not np.array_equal(rounded, arr):
            raise InputError(f"{name} must hold whole numbers (got dtype {arr.dtype} with "
                             f"fractional values)")
        arr = rounded
    if arr.size:
        amin, amax = arr.min(), arr.max()
        if amin < lo or amax > hi:
            raise InputError(f"{name} values must lie in [{lo}, {hi}], got [{amin}, {amax}]")
    return np.ascontiguousarray(arr.astype(dtype))


@dataclass(frozen=True, eq=False)
class Events:
    """``N`` change-detection events.

    Attributes:
        x: uint16 (N,) column in pixels, 0 = left.
        y: uint16 (N,) row in pixels, 0 = top.
        t: int64 (N,) time stamp in nanoseconds (the input's clock, e.g. ROS time).
        p: int8 (N,) polarity, 0 = OFF (darker), 1 = ON (brighter).

    Construction checks dtypes, dimensions and equal lengths (cheap, O(1)) and stores each
    array C-contiguous (a strided one is copied: the kernels take them as they are); value
    checks (polarity 0/1, bounds, ordering) are in :meth:`validate`.
    """

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray

    def __post_init__(self) -> None:
        _check_field("x", self.x, _X_DTYPE)
        _check_field("y", self.y, _Y_DTYPE)
        _check_field("t", self.t, _T_DTYPE)
        _check_field("p", self.p, _P_DTYPE)
        for name in ("x", "y", "t", "p"):
            a = getattr(self, name)
            if not a.flags.c_contiguous:
                object.__setattr__(self, name, np.ascontiguousarray(a))
        n = self.x.shape[0]
        if not (self.y.shape[0] == n and self.t.shape[0] == n and self.p.shape[0] == n):
            raise InputError(
                f"Events arrays must have equal lengths, got x={n}, y={self.y.shape[0]}, "
                f"t={self.t.shape[0]}, p={self.p.shape[0]}")

    # ----------------------------------------------------------------- construction
    @classmethod
    def _of_checked(cls, x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray) -> Events:
        """An event set of arrays known to pass :meth:`__post_init__`'s checks (the right
        dtypes, 1-D, C-contiguous, equal lengths): a slice of an event set's arrays, or
        arrays a kernel of this package filled. Built without the checks (~7 us each):
        the window cutter makes several per packet."""
        ev = object.__new__(cls)
        object.__setattr__(ev, "x", x)
        object.__setattr__(ev, "y", y)
        object.__setattr__(ev, "t", t)
        object.__setattr__(ev, "p", p)
        return ev

    @classmethod
    def empty(cls) -> Events:
        """An empty event set (all four arrays of length 0)."""
        return cls(np.empty(0, _X_DTYPE), np.empty(0, _Y_DTYPE), np.empty(0, _T_DTYPE),
                   np.empty(0, _P_DTYPE))

    @classmethod
    def from_arrays(cls, x: npt.ArrayLike, y: npt.ArrayLike, t: npt.ArrayLike,
                    p: npt.ArrayLike) -> Events:
        """Build from array-likes, converting dtypes with range checks.

        Args:
            x, y: (N,) pixel coordinates, whole numbers in [0, 65535].
            t: (N,) time stamps in integer nanoseconds (int64 range).
            p: (N,) polarity; bools, 0/1, or -1/+1 (-1 is mapped to 0).

        Raises:
            InputError: wrong shapes, fractional or out-of-range values.
        """
        p_arr = np.asarray(p)
        if p_arr.dtype != np.bool_ and p_arr.size and np.issubdtype(p_arr.dtype, np.number):
            vals = np.unique(p_arr)
            if not np.all(np.isin(vals, (-1, 0, 1))):
                raise InputError(f"polarity must be 0/1 (or -1/+1), got values {vals[:5]}")
            p_arr = (p_arr > 0)
        return cls(
            _to_int_array("x", x, _X_DTYPE, 0, 65535),
            _to_int_array("y", y, _Y_DTYPE, 0, 65535),
            _to_int_array("t", t, _T_DTYPE, -(2**63), 2**63 - 1),
            _to_int_array("p", p_arr, _P_DTYPE, 0, 1),
        )

    @staticmethod
    def concatenate(parts: Iterable[Events]) -> Events:
        """Concatenate event sets in the given order (no sorting); empty input -> empty."""
        items: Sequence[Events] = [e for e in parts]
        for e in items:
            if not isinstance(e, Events):
                raise InputError(f"Events.concatenate expects Events, got {type(e).__name__}")
        if not items:
            return Events.empty()
        if len(items) == 1:
            return items[0]
        return Events(
            np.concatenate([e.x for e in items]),
            np.concatenate([e.y for e in items]),
            np.concatenate([e.t for e in items]),
            np.concatenate([e.p for e in items]),
        )

    # ------------------------------------------------------------------- accessors
    def __len__(self) -> int:
        return int(self.x.shape[0])

    def __getitem__(self, index: slice | np.ndarray | Sequence[int]) -> Events:
        """Select events by a slice, a boolean mask (N,) or an integer index array."""
        if isinstance(index, (int, np.integer)):
            raise InputError("index Events with a slice, mask or index array "
                             "(a single integer would not give arrays)")
        if isinstance(index, slice) and index.step in (None, 1):
            # a contiguous run of C-contiguous 1-D arrays of equal length: the same holds
            return Events._of_checked(self.x[index], self.y[index], self.t[index], self.p[index])
        return Events(np.ascontiguousarray(self.x[index]), np.ascontiguousarray(self.y[index]),
                      np.ascontiguousarray(self.t[index]), np.ascontiguousarray(self.p[index]))

    def equals(self, other: object) -> bool:
        """True if ``other`` is an :class:`Events` with identical arrays."""
        return (isinstance(other, Events) and len(self) == len(other)
                and bool(np.array_equal(self.x, other.x)) and bool(np.array_equal(self.y, other.y))
                and bool(np.array_equal(self.t, other.t)) and bool(np.array_equal(self.p, other.p)))

    def is_sorted(self) -> bool:
        """True if ``t`` is non-decreasing."""
        return bool(len(self) < 2 or np.all(self.t[1:] >= self.t[:-1]))

    def sorted_by_time(self) -> Events:
        """A copy ordered by ``t`` (stable, so equal stamps keep their order)."""
        if self.is_sorted():
            return self
        order = np.argsort(self.t, kind="stable")
        return self[order]

    @property
    def duration_ns(self) -> int:
        """``t[-1] - t[0]`` in ns (0 for fewer than two events)."""
        return int(self.t[-1] - self.t[0]) if len(self) >= 2 else 0

    def validate(self, width: int | None = None, height: int | None = None, *,
                 require_sorted: bool = False) -> Events:
        """Check values; return ``self`` so calls can be chained.

        Args:
            width, height: if given, every ``x < width`` and ``y < height``.
            require_sorted: if True, ``t`` must be non-decreasing.

        Raises:
            InputError: polarity not 0/1, coordinates out of the sensor, or unsorted time.
        """
        validate_events(self, width, height, require_sorted=require_sorted)
        return self

    def __repr__(self) -> str:
        n = len(self)
        if n == 0:
            return "Events(n=0)"
        return f"Events(n={n}, t=[{int(self.t[0])}..{int(self.t[-1])}] ns)"


def validate_events(ev: Events, width: int | None = None, height: int | None = None, *,
                    require_sorted: bool = False) -> None:
    """Check an :class:`Events` value by value (see :meth:`Events.validate`).

    Raises:
        InputError: with a one-line description of the first problem found.
    """
    if not isinstance(ev, Events):
        raise InputError(f"expected Events, got {type(ev).__name__}")
    n = len(ev)
    if n == 0:
        return
    if ev.p.min() < 0 or ev.p.max() > 1:
        raise InputError("Events.p must hold 0 (OFF) or 1 (ON) only; "
                         f"got values in [{ev.p.min()}, {ev.p.max()}]")
    if width is not None:
        if int(ev.x.max()) >= int(width):
            raise InputError(f"event x = {int(ev.x.max())} lies outside the sensor width {width}; "
                             "check the camera resolution")
    if height is not None:
        if int(ev.y.max()) >= int(height):
            raise InputError(f"event y = {int(ev.y.max())} lies outside the sensor height "
                             f"{height}; check the camera resolution")
    if require_sorted and not ev.is_sorted():
        i = int(np.argmax(ev.t[1:] < ev.t[:-1]))
        raise InputError(f"event time stamps decrease at index {i + 1} "
                         f"({int(ev.t[i])} -> {int(ev.t[i + 1])} ns); sort them first "
                         "(Events.sorted_by_time())")


@dataclass(frozen=True, eq=False)
class Triggers:
    """``M`` external-trigger pulses (evt3 EXT_TRIGGER words).

    Attributes:
        t: int64 (M,) time stamp in nanoseconds (same clock as the events).
        edge: uint8 (M,) 0 = falling, 1 = rising.
        id: uint8 (M,) trigger channel id (0..15).
    """

    t: np.ndarray
    edge: np.ndarray
    id: np.ndarray

    def __post_init__(self) -> None:
        for name, arr, dt in (("t", self.t, _T_DTYPE), ("edge", self.edge, np.dtype(np.uint8)),
                              ("id", self.id, np.dtype(np.uint8))):
            if not isinstance(arr, np.ndarray) or arr.dtype != dt or arr.ndim != 1:
                raise InputError(f"Triggers.{name} must be a 1-D {dt} numpy array")
        if not (self.t.shape == self.edge.shape == self.id.shape):
            raise InputError("Triggers arrays must have equal lengths")

    @classmethod
    def empty(cls) -> Triggers:
        """No trigger pulses."""
        return cls(np.empty(0, _T_DTYPE), np.empty(0, np.uint8), np.empty(0, np.uint8))

    @staticmethod
    def concatenate(parts: Iterable[Triggers]) -> Triggers:
        """Concatenate in the given order; empty input -> empty."""
        items = [e for e in parts]
        if not items:
            return Triggers.empty()
        if len(items) == 1:
            return items[0]
        return Triggers(np.concatenate([e.t for e in items]),
                        np.concatenate([e.edge for e in items]),
                        np.concatenate([e.id for e in items]))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __repr__(self) -> str:
        return f"Triggers(n={len(self)})"
