"""Readers of the Event Camera Dataset's text files (Mueggler et al., IJRR 2017), and of
events files (``events.txt`` or ``.npz``).

The formats (whitespace-separated columns, one record a line; ``#`` starts a comment,
whole-line or trailing; blank lines are skipped: :mod:`cm_bnb_ros.io.text_tables`):

* ``events.txt``       ``t x y p``  -- seconds, pixel column, pixel row, polarity 0/1;
* ``calib.txt``        ``fx fy cx cy k1 k2 p1 p2 k3`` (pixels; plumb_bob), optionally
  followed (on the same or the next line) by ``width height``;
* ``imu.txt``          ``t ax ay az gx gy gz`` -- seconds, m/s^2, rad/s;
* ``groundtruth.txt``  ``t px py pz qx qy qz qw`` -- seconds, metres, unit quaternion
  (Hamilton, ``x y z w`` order: the camera's orientation in the world).

:func:`read_events_txt` gives :class:`~cm_bnb_ros.io.events.Events` with the times as
exact int64 nanoseconds (see :func:`~cm_bnb_ros.io.text_tables.read_timed_table`).
:func:`read_event_file` reads one window of events for ``cm-bnb solve``: an
``events.txt``-style text file or an ``.npz`` archive of arrays ``t, x, y, p``, as float
seconds and (integer or sub-pixel) coordinates.

Every problem is an :class:`~cm_bnb_ros.errors.InputError` (for :func:`read_event_file`
an :class:`EventFileError`) whose one-line message names the file and, for a malformed
record, its line number and what was expected.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.io.text_tables import (
    check_file,
    data_lines,
    first_bad_line,
    load_table,
    read_timed_table,
    row_error,
)

__all__ = [
    "ImuSamples",
    "PoseSamples",
    "EventFileError",
    "read_events_txt",
    "read_event_file",
    "is_npz_file",
    "read_calib_txt",
    "read_imu_txt",
    "read_groundtruth_txt",
    "DEFAULT_SIZE",
]

#: Sensor size assumed when calib.txt gives none: the DAVIS240C's (width, height).
DEFAULT_SIZE: tuple[int, int] = (240, 180)

_QUAT_NORM_TOL = 1e-2


@dataclass(frozen=True, eq=False)
class ImuSamples:
    """``M`` IMU samples (imu.txt).

    Attributes:
        t_ns: int64 (M,) time stamps, ns.
        accel: float64 (M, 3) linear acceleration ``ax ay az``, m/s^2.
        gyro: float64 (M, 3) angular velocity ``gx gy gz``, rad/s (the DAVIS driver gives
            it in the camera's axes).
    """

    t_ns: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True, eq=False)
class PoseSamples:
    """``M`` poses (groundtruth.txt).

    Attributes:
        t_ns: int64 (M,) time stamps, ns.
        position: float64 (M, 3) ``px py pz``, metres.
        quaternion: float64 (M, 4) orientation ``qx qy qz qw`` (unit norm, renormalised).
    """

    t_ns: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


# ------------------------------------------------------------------------------ events
def read_events_txt(path: str | Path) -> Events:
    """Read an ``events.txt`` (``t x y p``: seconds, pixels, polarity 0/1).

    Returns:
        :class:`Events` in file order: x, y uint16, t int64 ns (exact), p int8.

    Raises:
        InputError: see :func:`~cm_bnb_ros.io.text_tables.read_timed_table`; also a pixel
            coordinate that is not a whole number in [0, 65535] or a polarity other than
            0/1 (with its line number).
    """
    p = Path(path).expanduser()
    t_ns, v = read_timed_table(p, ("t", "x", "y", "p"), "events")
    for col, name in ((0, "x"), (1, "y")):
        c = v[:, col]
        bad = (c != np.floor(c)) | (c < 0) | (c > 65535)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise row_error(p, row, f"pixel {name} = {float(c[row])!r} is not a whole number in "
                            "[0, 65535]; expected 't x y p' with integer pixel coordinates")
    pol = v[:, 2]
    bad = (pol != 0.0) & (pol != 1.0)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise row_error(p, row, f"polarity p = {float(pol[row])!r}; expected 0 (OFF) or 1 (ON)")
    return Events(v[:, 0].astype(np.uint16), v[:, 1].astype(np.uint16), t_ns,
                  pol.astype(np.int8))


# ---------------------------------------------------------------- events files (solve)
class EventFileError(InputError):
    """An events file is missing, unreadable, malformed or holds invalid values."""


_EVENT_COLUMNS = ("t", "x", "y", "p")
_EVENT_EXPECTED = ("4 whitespace-separated numbers 't x y p' (seconds, pixel x, pixel y, "
                   "polarity 0/1)")
_ZIP_MAGIC = b"PK\x03\x04"
# Pixel coordinates this large cannot be in any image; they stay float (and fail the
# caller's image-bounds check) instead of overflowing an integer conversion.
_INT_PIXEL_LIMIT = 2.0 ** 31


def read_event_file(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read and validate an events file: ``events.txt``-style text or an ``.npz``.

    The text form is lines ``t x y p`` (seconds, pixel column and row, polarity 0/1); the
    ``.npz`` form (``numpy.savez``) holds 1-D arrays ``t``, ``x``, ``y``, ``p`` of equal
    length. A file is read as ``.npz`` when :func:`is_npz_file` says so, else as text.

    Args:
        path: the file.

    Returns:
        ``(t, x, y, p)``: ``t`` float64 (N,) seconds; ``x``, ``y`` int64 (N,) pixels when
        every coordinate is integer-valued (so :meth:`Problem.from_events` uses its bearing
        table), float64 otherwise; ``p`` int8 (N,) with values 0/1. ``N >= 1``.

    Raises:
        EventFileError: the file does not exist or cannot be read; a text line that is not
            four numbers (the message gives its line number and what was expected); a
            non-finite value; a polarity other than 0/1; an ``.npz`` that is not a valid
            archive, lacks one of ``t, x, y, p``, or holds arrays that are not 1-D numeric
            arrays of equal length; no events at all.
    """
    p = Path(path)
    return _read_npz(p) if is_npz_file(p) else _read_event_text(p)


def is_npz_file(path: str | Path) -> bool:
    """Whether :func:`read_event_file` reads ``path`` as an ``.npz`` archive: its name ends
    in ``.npz`` or it starts with the zip signature (else it is text, whose line numbers
    locate an event: :func:`~cm_bnb_ros.io.text_tables.line_of_row`).

    Raises:
        EventFileError: the file does not exist, is a directory or cannot be read.
    """
    p = Path(path)
    if not p.exists():
        raise EventFileError(f"events file {str(p)!r} does not exist")
    if p.is_dir():
        raise EventFileError(f"events file {str(p)!r} is a directory, not a file")
    try:
        with open(p, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise EventFileError(f"cannot read events file {str(p)!r}: {exc.strerror or exc}") from None
    return p.suffix.lower() == ".npz" or head == _ZIP_MAGIC


def _pixels(a: np.ndarray) -> np.ndarray:
    """Integer-valued coordinates as int64 (bearing-table path), others as float64."""
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(np.int64, copy=False)
    f = np.ascontiguousarray(a, dtype=np.float64)
    if f.size and np.all(np.abs(f) < _INT_PIXEL_LIMIT) and np.all(f == np.floor(f)):
        return f.astype(np.int64)
    return f


def _polarity_problem(fields: list[str], values: list[float]) -> str | None:
    if values[3] not in (0.0, 1.0):
        return f"polarity p is {fields[3]!r}; expected 0 or 1"
    return None


def _first_bad_event_line(path: Path) -> str | None:
    return first_bad_line(path, _EVENT_COLUMNS, _EVENT_EXPECTED, columns="'t x y p'",
                          check=_polarity_problem, file=f"events file {str(path)!r}")


def _read_event_text(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fast path :func:`load_table`; on any problem a line-by-line scan names the first bad
    line."""
    try:
        data = load_table(path)
    except ValueError as exc:  # includes UnicodeDecodeError
        raise EventFileError(_first_bad_event_line(path)
                             or f"{path}: cannot parse: {' '.join(str(exc).split())}") from None
    except OSError as exc:
        raise EventFileError(f"cannot read events file {str(path)!r}: {exc.strerror or exc}") from None
    if data.shape[0] == 0:
        raise EventFileError(f"{path}: no events (the file is empty or holds only comments and "
                             f"blank lines); expected lines of {_EVENT_EXPECTED}")
    if data.shape[1] != 4:
        raise EventFileError(_first_bad_event_line(path)
                             or f"{path}: expected 4 columns 't x y p', got {data.shape[1]}")
    t, x, y, p = (np.ascontiguousarray(data[:, k]) for k in range(4))
    ok = np.isfinite(data).all(axis=1) & ((p == 0.0) | (p == 1.0))
    if not ok.all():
        row = int(np.flatnonzero(~ok)[0])
        raise EventFileError(_first_bad_event_line(path)
                             or f"{path}: event {row} (0-based) has a non-finite value or a "
                                "polarity other than 0/1")
    return t, _pixels(x), _pixels(y), p.astype(np.int8)


def _read_npz(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise EventFileError(f"{path}: holds a single array, not an .npz archive with "
                                     "arrays t, x, y, p")
            missing = [k for k in _EVENT_COLUMNS if k not in z.files]
            if missing:
                have = ", ".join(sorted(z.files)) or "none"
                raise EventFileError(f"{path}: the .npz lacks array(s) {', '.join(missing)} "
                                     f"(it has: {have}); expected arrays t, x, y, p")
            arrays = {k: np.asarray(z[k]) for k in _EVENT_COLUMNS}
    except EventFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise EventFileError(f"{path}: not a readable .npz archive of arrays t, x, y, p "
                             f"({' '.join(str(exc).split())})") from None
    for k, a in arrays.items():
        if a.ndim != 1:
            raise EventFileError(f"{path}: array {k} must be 1-D; got shape {a.shape}")
        if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)
                or a.dtype == np.bool_):
            raise EventFileError(f"{path}: array {k} must be numeric; got dtype {a.dtype}")
    sizes = {k: a.size for k, a in arrays.items()}
    if len(set(sizes.values())) != 1:
        raise EventFileError(f"{path}: arrays t, x, y, p must have equal lengths; got "
                             + ", ".join(f"{k}={n}" for k, n in sizes.items()))
    if sizes["t"] == 0:
        raise EventFileError(f"{path}: no events (the arrays t, x, y, p are empty)")
    for k, a in arrays.items():
        if np.issubdtype(a.dtype, np.floating):
            bad = ~np.isfinite(a)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise EventFileError(f"{path}: array {k} has {int(bad.sum())} non-finite value(s) "
                                     f"(first at index {i}: {a[i]!r})")
    p = arrays["p"]
    badp = ~((p == 0) | (p == 1))
    if badp.any():
        i = int(np.flatnonzero(badp)[0])
        raise EventFileError(f"{path}: polarity p[{i}] is {p[i]!r}; expected 0 or 1")
    t = np.ascontiguousarray(arrays["t"], dtype=np.float64)
    return t, _pixels(arrays["x"]), _pixels(arrays["y"]), p.astype(np.int8)


# ---------------------------------------------------------------------------- calib.txt
def read_calib_txt(path: str | Path, *, default_size: tuple[int, int] = DEFAULT_SIZE
                   ) -> CameraModel:
    """Read a ``calib.txt``: ``fx fy cx cy k1 k2 p1 p2 k3`` then optionally ``width height``.

    Also accepted: ``fx fy cx cy`` (no distortion) and ``fx fy cx cy k1 k2 p1 p2``
    (``k3 = 0``); the size may follow on the same line or the next one.

    Args:
        path: the file.
        default_size: ``(width, height)`` when the file gives none (the DAVIS240C's).

    Returns:
        The :class:`~cm_bnb_ros.core.model.camera.CameraModel`.

    Raises:
        InputError: missing file, no data, a non-number, a wrong count of numbers, a
            non-integer or non-positive size, or values the camera model rejects.
    """
    p = Path(path).expanduser()
    check_file(p, "calibration")
    expected = ("'fx fy cx cy k1 k2 p1 p2 k3' (pixels, plumb_bob), optionally followed by "
                "'width height'")
    lines: list[tuple[int, list[float]]] = []
    try:
        for lineno, line, fields in data_lines(p):
            if line is None:
                raise InputError(f"{p}: line {lineno}: not UTF-8 text; expected {expected}")
            vals = []
            for tok in fields:
                try:
                    if "_" in tok:
                        raise ValueError
                    v = float(tok)
                except ValueError:
                    raise InputError(f"{p}: line {lineno}: {tok!r} is not a number; expected "
                                     f"{expected}") from None
                if not math.isfinite(v):
                    raise InputError(f"{p}: line {lineno}: {tok!r} is not a finite number")
                vals.append(v)
            lines.append((lineno, vals))
    except OSError as e:
        raise InputError(f"cannot read calibration file {str(p)!r}: {e.strerror or e}") from None
    if not lines:
        raise InputError(f"{p}: no calibration (the file is empty or holds only comments); "
                         f"expected {expected}")
    lineno, first = lines[0]
    size_vals: list[float] | None = None
    size_line = lineno
    if len(first) == 11:
        first, size_vals = first[:9], first[9:]
    if len(first) not in (4, 8, 9):
        raise InputError(f"{p}: line {lineno}: expected 9 numbers (or 4 without distortion, "
                         f"or 11 with the size), got {len(first)}; expected {expected}")
    rest = lines[1:]
    if rest and size_vals is None:
        size_line, size_vals = rest[0]
        rest = rest[1:]
        if len(size_vals) != 2:
            raise InputError(f"{p}: line {size_line}: expected 'width height' (2 integers), "
                             f"got {len(size_vals)} numbers")
    if rest:
        raise InputError(f"{p}: line {rest[0][0]}: unexpected extra data after the "
                         f"calibration; expected {expected}")
    if size_vals is None:
        width, height = default_size
    else:
        if any(v != int(v) or v < 1 for v in size_vals):
            raise InputError(f"{p}: line {size_line}: the image size {size_vals} must be two "
                             "positive integers 'width height'")
        width, height = int(size_vals[0]), int(size_vals[1])
    fx, fy, cx, cy = first[:4]
    dist = tuple(first[4:]) + (0.0,) * (9 - len(first)) if len(first) > 4 else (0.0,) * 5
    try:
        return CameraModel(fx, fy, cx, cy, width, height, dist)  # type: ignore[arg-type]
    except InputError as e:
        raise InputError(f"{p}: line {lineno}: {e}") from None


# ------------------------------------------------------------------ imu / ground truth
def read_imu_txt(path: str | Path) -> ImuSamples:
    """Read an ``imu.txt`` (``t ax ay az gx gy gz``: seconds, m/s^2, rad/s).

    Raises:
        InputError: see :func:`~cm_bnb_ros.io.text_tables.read_timed_table`.
    """
    t_ns, v = read_timed_table(path, ("t", "ax", "ay", "az", "gx", "gy", "gz"), "IMU")
    return ImuSamples(t_ns, np.ascontiguousarray(v[:, 0:3]), np.ascontiguousarray(v[:, 3:6]))


def read_groundtruth_txt(path: str | Path) -> PoseSamples:
    """Read a ``groundtruth.txt`` (``t px py pz qx qy qz qw``: seconds, metres, quaternion).

    Quaternions are renormalised; a norm off 1 by more than 1e-2 is rejected.

    Raises:
        InputError: see :func:`~cm_bnb_ros.io.text_tables.read_timed_table`; also a
            quaternion that is not of unit norm (with its line number: columns swapped or
            not a pose file?).
    """
    p = Path(path).expanduser()
    t_ns, v = read_timed_table(p, ("t", "px", "py", "pz", "qx", "qy", "qz", "qw"),
                               "ground-truth")
    q = v[:, 3:7]
    norm = np.linalg.norm(q, axis=1)
    bad = np.abs(norm - 1.0) > _QUAT_NORM_TOL
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise row_error(p, row, f"quaternion (qx qy qz qw) has norm {norm[row]:.6g}, not 1; "
                        "expected 't px py pz qx qy qz qw'")
    return PoseSamples(t_ns, np.ascontiguousarray(v[:, 0:3]),
                       np.ascontiguousarray(q / norm[:, None]))
