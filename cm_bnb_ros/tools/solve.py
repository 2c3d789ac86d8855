"""``cm-bnb solve``: solve one window of events read from a file.

The events file is either

* a text file of lines ``t x y p`` -- the Event Camera Dataset's ``events.txt``: time in
  seconds, pixel column and row, polarity 0/1, separated by whitespace; ``#`` starts a
  comment (whole-line or trailing) and blank lines are skipped; or
* an ``.npz`` archive (``numpy.savez``) with 1-D arrays ``t``, ``x``, ``y``, ``p`` of equal
  length.

:func:`load_events_file` reads and validates it; :func:`run_solve` builds the camera and
the :class:`~cm_bnb_ros.core.problem.Problem`, runs the chosen method and returns the
JSON-ready result; :func:`format_summary` renders that result for people.

Every input problem is reported as an :class:`~cm_bnb_ros.errors.InputError` (events
file) or :class:`~cm_bnb_ros.errors.ConfigError` (options) with a one-line message that
names the file, the line and what was expected; the command line turns them into exit
code 2. The solver modules (numba) are imported only once the input has been validated.
"""

from __future__ import annotations

import math
import warnings
import zipfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.io.ecd import data_lines, line_of_row
from cm_bnb_ros.pipeline.solving import METHODS  # the values of --method (re-exported)
from cm_bnb_ros.pipeline.solving import OPTION_NAMES, check_settings

__all__ = [
    "EventFileError", "METHODS", "RESULT_KEYS", "load_events_file", "parse_floats",
    "run_solve", "format_summary",
]

#: Keys of the result of :func:`run_solve` (the ``--json`` object), in output order.
RESULT_KEYS = ("omega", "contrast", "upper_bound", "gap", "status", "iterations",
               "bound_evaluations", "n_events", "n_total", "seconds", "method", "objective")

_COLUMNS = ("t", "x", "y", "p")
_EXPECTED = "4 whitespace-separated numbers 't x y p' (seconds, pixel x, pixel y, polarity 0/1)"
_ZIP_MAGIC = b"PK\x03\x04"
# Pixel coordinates this large cannot be in any image; they stay float (and fail the
# image-bounds check) instead of overflowing an integer conversion.
_INT_PIXEL_LIMIT = 2.0 ** 31


class EventFileError(InputError):
    """An events file is missing, unreadable, malformed or holds invalid values."""


# ----------------------------------------------------------------------------- loading
def load_events_file(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read and validate an events file (``events.txt``-style text, or ``.npz``).

    A file is read as ``.npz`` when its name ends in ``.npz`` or it starts with the zip
    signature; otherwise as text.

    Args:
        path: the file.
    Returns:
        ``(t, x, y, p)``: ``t`` float64 (N,) seconds; ``x``, ``y`` int64 (N,) when every
        coordinate is integer-valued (so :meth:`Problem.from_events` uses its bearing
        table), float64 otherwise; ``p`` int8 (N,) with values 0/1. ``N >= 1``.
    Raises:
        EventFileError: the file does not exist or cannot be read; a text line that is not
            four numbers (the message gives its line number and what was expected); a
            non-finite value; a polarity other than 0/1; an ``.npz`` that is not a valid
            archive, lacks one of ``t, x, y, p``, or holds arrays that are not 1-D numeric
            arrays of equal length; no events at all.
    """
    return _load(Path(path))[0]


def _load(path: Path) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], bool]:
    """:func:`load_events_file` plus whether the file was text (line numbers make sense)."""
    if not path.exists():
        raise EventFileError(f"events file {str(path)!r} does not exist")
    if path.is_dir():
        raise EventFileError(f"events file {str(path)!r} is a directory, not a file")
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise EventFileError(f"cannot read events file {str(path)!r}: {exc.strerror or exc}") from None
    if path.suffix.lower() == ".npz" or head == _ZIP_MAGIC:
        return _load_npz(path), False
    return _load_text(path), True


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _snippet(line: str, limit: int = 60) -> str:
    s = line.strip()
    return repr(s if len(s) <= limit else s[:limit] + "...")


def _pixels(a: np.ndarray) -> np.ndarray:
    """Integer-valued coordinates as int64 (bearing-table path), others as float64."""
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(np.int64, copy=False)
    f = np.ascontiguousarray(a, dtype=np.float64)
    if f.size and np.all(np.abs(f) < _INT_PIXEL_LIMIT) and np.all(f == np.floor(f)):
        return f.astype(np.int64)
    return f


def _load_text(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fast path ``np.loadtxt``; on any problem a line-by-line scan names the first bad line."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": reported below
            data = np.loadtxt(path, dtype=np.float64, comments="#", ndmin=2, encoding="utf-8-sig")
    except ValueError as exc:  # includes UnicodeDecodeError
        raise EventFileError(_first_bad_line(path) or f"{path}: cannot parse: {_one_line(exc)}") from None
    except OSError as exc:
        raise EventFileError(f"cannot read events file {str(path)!r}: {exc.strerror or exc}") from None
    if data.shape[0] == 0:
        raise EventFileError(f"{path}: no events (the file is empty or holds only comments and "
                             f"blank lines); expected lines of {_EXPECTED}")
    if data.shape[1] != 4:
        raise EventFileError(_first_bad_line(path)
                             or f"{path}: expected 4 columns 't x y p', got {data.shape[1]}")
    t, x, y, p = (np.ascontiguousarray(data[:, k]) for k in range(4))
    ok = np.isfinite(data).all(axis=1) & ((p == 0.0) | (p == 1.0))
    if not ok.all():
        row = int(np.flatnonzero(~ok)[0])
        raise EventFileError(_first_bad_line(path)
                             or f"{path}: event {row} (0-based) has a non-finite value or a polarity "
                                "other than 0/1")
    return t, _pixels(x), _pixels(y), p.astype(np.int8)


def _first_bad_line(path: Path) -> str | None:
    """Message naming the first line that is not a valid event, or None if all are."""
    try:
        for lineno, line, fields in data_lines(path):
            where = f"{path}: line {lineno}"
            if line is None:
                return f"{where}: not UTF-8 text; expected {_EXPECTED}"
            if len(fields) != 4:
                return (f"{where}: expected 4 columns 't x y p', got {len(fields)} "
                        f"({_snippet(line)})")
            values = []
            for name, tok in zip(_COLUMNS, fields):
                try:
                    if "_" in tok:  # Python's float() accepts 1_0; np.loadtxt does not
                        raise ValueError
                    v = float(tok)
                except ValueError:
                    return f"{where}: column {name} is {tok!r}, not a number; expected {_EXPECTED}"
                if not math.isfinite(v):
                    return f"{where}: column {name} is {tok!r}, not a finite number"
                values.append(v)
            if values[3] not in (0.0, 1.0):
                return f"{where}: polarity p is {fields[3]!r}; expected 0 or 1"
    except OSError as exc:
        return f"cannot read events file {str(path)!r}: {exc.strerror or exc}"
    return None


def _load_npz(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise EventFileError(f"{path}: holds a single array, not an .npz archive with "
                                     "arrays t, x, y, p")
            missing = [k for k in _COLUMNS if k not in z.files]
            if missing:
                have = ", ".join(sorted(z.files)) or "none"
                raise EventFileError(f"{path}: the .npz lacks array(s) {', '.join(missing)} "
                                     f"(it has: {have}); expected arrays t, x, y, p")
            arrays = {k: np.asarray(z[k]) for k in _COLUMNS}
    except EventFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise EventFileError(f"{path}: not a readable .npz archive of arrays t, x, y, p "
                             f"({_one_line(exc)})") from None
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


# ----------------------------------------------------------------------------- options
def parse_floats(value: Any, n: int, option: str, names: str) -> tuple[float, ...] | None:
    """Parse ``n`` finite comma-separated numbers (or a sequence of them).

    Args:
        value: ``None`` (returned as is), a string ``"a,b,c"`` or a sequence of numbers.
        n: how many numbers are required.
        option: the option's name for messages (``"--init"``).
        names: what the numbers are, for messages (``"wx,wy,wz"``).
    Raises:
        ConfigError: not exactly ``n`` finite numbers.
    """
    if value is None:
        return None
    expected = f"{option} must be {n} comma-separated numbers {names}"
    if isinstance(value, str):
        parts = [s.strip() for s in value.split(",")]
    elif isinstance(value, Sequence) or isinstance(value, np.ndarray):
        parts = list(value)
    else:
        raise ConfigError(f"{expected}; got {value!r}")
    if len(parts) != n:
        raise ConfigError(f"{expected}; got {len(parts)} value(s) in {value!r}")
    out = []
    for s in parts:
        try:
            v = float(s)
        except (TypeError, ValueError):
            raise ConfigError(f"{expected}; {s!r} is not a number") from None
        if not math.isfinite(v):
            raise ConfigError(f"{expected}; {s!r} is not finite")
        out.append(v)
    return tuple(out)


def _opt(args: Any, name: str, default: Any = None) -> Any:
    v = getattr(args, name, default)
    return default if v is None else v


def _check_number(value: Any, option: str, *, positive: bool, allow_inf: bool = False) -> float:
    what = "> 0" if positive else ">= 0"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{option} must be a number {what}; got {value!r}") from None
    if math.isnan(v) or (math.isinf(v) and not allow_inf) or (v <= 0 if positive else v < 0):
        raise ConfigError(f"{option} must be a {'' if allow_inf else 'finite '}number {what}; got {value!r}")
    return v


def _json_float(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


# ----------------------------------------------------------------------------- solving
def run_solve(args: Any) -> dict:
    """Solve one window read from ``args.events``.

    Args:
        args: an ``argparse.Namespace`` (or any object) with attributes ``events`` (path),
            ``fx, fy, cx, cy`` (pixels), ``width, height`` (pixels), ``rmax`` (rad/s), and
            optionally ``dist`` ("k1,k2,p1,p2,k3" or 5 numbers), ``tol`` (default 1e-3),
            ``rel_tol`` (0), ``method`` (one of :data:`METHODS`, default ``"bnb"``),
            ``init`` ("wx,wy,wz" or 3 numbers), ``max_events``, ``time_limit`` (seconds),
            ``max_iterations`` (BnB boxes, default 1000000), ``no_multistart``
            (False), ``seed`` (0).
    Returns:
        A JSON-ready dict with exactly the keys :data:`RESULT_KEYS`: ``omega`` (3 floats,
        rad/s), ``contrast`` (the discrete contrast at ``omega`` for every method),
        ``upper_bound`` and ``gap`` (of the solver's objective, see ``objective``; None for
        the local methods, which certify nothing), ``status``, ``iterations``,
        ``bound_evaluations``, ``n_events`` (used), ``n_total`` (in the file),
        ``seconds`` (solver wall time), ``method``, ``objective``.
    Raises:
        ConfigError: a bad option (unknown method, ``rmax <= 0``, negative tolerance, bad
            ``dist``/``init``, ...).
        InputError: a bad events file or camera, events outside the image.
        SolverError: the local solver cannot start (reward overflow).
    """
    from cm_bnb_ros.core.camera import CameraModel
    from cm_bnb_ros.core.problem import Problem

    method = _opt(args, "method", "bnb")
    if method not in METHODS:
        raise ConfigError(f"--method must be one of {', '.join(METHODS)}; got {method!r}")
    r_max = _check_number(_opt(args, "rmax"), "--rmax", positive=True)
    tol = _check_number(_opt(args, "tol", 1e-3), "--tol", positive=False)
    rel_tol = _check_number(_opt(args, "rel_tol", 0.0), "--rel-tol", positive=False)
    time_limit = _check_number(_opt(args, "time_limit", math.inf), "--time-limit", positive=True,
                               allow_inf=True)
    max_iterations = _opt(args, "max_iterations", 1_000_000)
    check_settings(OPTION_NAMES, method=method, r_max=r_max, tol=tol, rel_tol=rel_tol,
                   time_limit_s=time_limit, t_ref=_opt(args, "t_ref", "start"),
                   max_iterations=max_iterations)
    max_events = _opt(args, "max_events")
    if max_events is not None:
        if isinstance(max_events, bool) or not isinstance(max_events, (int, np.integer)) \
                or max_events < 1:
            raise ConfigError(f"--max-events must be a positive integer; got {max_events!r}")
        max_events = int(max_events)
    seed = _opt(args, "seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(f"--seed must be an integer; got {seed!r}")
    dist = parse_floats(_opt(args, "dist"), 5, "--dist", "k1,k2,p1,p2,k3") or (0.0,) * 5
    init = parse_floats(_opt(args, "init"), 3, "--init", "wx,wy,wz")
    camera = CameraModel(args.fx, args.fy, args.cx, args.cy, args.width, args.height, dist=dist)

    path = Path(args.events)
    (t, x, y, _p), is_text = _load(path)
    _check_in_image(path, is_text, x, y, camera)
    problem = Problem.from_events(t, x, y, camera, max_events=max_events, seed=int(seed),
                                  t_ref=_opt(args, "t_ref", "start"))

    from cm_bnb_ros.pipeline.solving import SolveSettings, solve_problem

    settings = SolveSettings(method=method, r_max=r_max, tol=tol, rel_tol=rel_tol,
                             time_limit_s=time_limit, max_iterations=int(max_iterations),
                             multistart=not bool(_opt(args, "no_multistart", False)))
    res, contrast = solve_problem(settings, problem, init)
    omega = np.asarray(res.omega, np.float64)
    return {
        "omega": [float(v) for v in omega],
        "contrast": float(contrast),
        "upper_bound": _json_float(res.upper_bound),
        "gap": _json_float(res.gap),
        "status": str(res.status),
        "iterations": int(res.iterations),
        "bound_evaluations": int(res.bound_evaluations),
        "n_events": int(res.n_events),
        "n_total": int(res.n_total),
        "seconds": float(res.seconds),
        "method": method,
        "objective": str(res.objective),
    }


def _check_in_image(path: Path, is_text: bool, x: np.ndarray, y: np.ndarray, camera: Any) -> None:
    """Report events outside the image with the file's line number (text) or index (npz)."""
    w, h = camera.width, camera.height
    bad = (x < 0) | (x > w - 1) | (y < 0) | (y > h - 1)
    if not bad.any():
        return
    i = int(np.flatnonzero(bad)[0])
    lineno = line_of_row(path, i) if is_text else None
    where = f"line {lineno}" if lineno is not None else f"event index {i}"
    raise InputError(
        f"{path}: {int(bad.sum())} event(s) lie outside the {w}x{h} image (x must be in "
        f"[0, {w - 1}], y in [0, {h - 1}]); first at {where}: x={x[i]:g}, y={y[i]:g}; "
        "check --width/--height")


def format_summary(result: dict) -> str:
    """A short human-readable rendering of a :func:`run_solve` result."""
    w = result["omega"]
    norm = math.sqrt(sum(v * v for v in w))

    def num(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.6g}"

    lines = [
        f"method     {result['method']} ({result['objective']} objective), "
        f"{result['n_events']} of {result['n_total']} events",
        f"omega      [{w[0]:+.6f}, {w[1]:+.6f}, {w[2]:+.6f}] rad/s  (|omega| = {norm:.6f})",
        f"contrast   {result['contrast']:.6g} (discrete)",
    ]
    if result["upper_bound"] is None:
        lines.append("bound      none (local method: no optimality certificate)")
    else:
        lines.append(f"bound      {num(result['upper_bound'])} (gap {num(result['gap'])}, "
                     f"{result['objective']} objective)")
    lines.append(f"status     {result['status']}: {result['iterations']} iterations, "
                 f"{result['bound_evaluations']} bound evaluations, {result['seconds']:.3f} s")
    return "\n".join(lines)
