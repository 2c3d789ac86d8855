"""A branch-and-bound search's state on disk: save it, and resume the same search later.

:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` keeps everything its certificate rests on in a
:class:`SearchState`: the open boxes (bound, centre, half-width), the incumbent, the largest
bound of a discarded box and its counters. Saved (:func:`save_checkpoint`) and loaded
(:func:`load_checkpoint`), a search continues where it stopped: every point of the ball is
still in an open box or in a discarded one whose bound is covered by ``pruned_upper`` or the
tolerance (the driver's invariant), so a resumed search reaches a valid certificate, and
the same one as an uninterrupted search when the boxes are expanded in the same order.

What ties a checkpoint to its search (its *key*): a SHA-256 of the window (the events'
bearings and times, the camera, ``n_total``, the reference time) and the settings that
change what a bound or a discard means (``r_max``, ``tol``, ``rel_tol``, the objective, the
kernel, the bound families and their thresholds). Budgets (time, iterations), the search
order, threads and the primal heuristics may change between runs: none of them changes a
bound or the discard rule. :func:`load_checkpoint` refuses a file made for another window or
with other settings, naming what differs.

The file is a numpy ``.npz`` archive (no pickles): arrays ``bound`` (K,), ``half`` (K,),
``centre`` (K, 3) and ``best_w`` (3,), all float64, ``order`` (K,) int64, and ``meta``, a JSON string with the
format version, the key, the settings and the scalars. It is written to a temporary file
beside the target and renamed over it, so a crash while saving leaves the previous
checkpoint intact.

A box's engine record (the discrete engine's sure/maybe classification of its events) is
not saved: a resumed box is expanded from the root's record, which classifies all its
events afresh (the same bound, computed from scratch).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["CHECKPOINT_FORMAT", "SearchState", "search_key", "save_checkpoint",
           "load_checkpoint"]

#: The format of the ``meta`` record; a file of another format is refused.
CHECKPOINT_FORMAT = "cm_bnb_ros.checkpoint/1"

#: BnBConfig fields that change what a bound or a discard means (the checkpoint's key).
_KEY_SETTINGS = ("r_max", "tol", "rel_tol", "objective", "sigma", "truncate", "mass_bound",
                 "taylor_radius", "pair_radius", "pair_tile")


@dataclass
class SearchState:
    """What a search has proved so far (everything a resumed search needs).

    Attributes:
        bound: float64 (K,), the open boxes' upper bounds.
        half: float64 (K,), their half-widths, rad/s.
        centre: float64 (K, 3), their centres, rad/s.
        order: int64 (K,), their places in the queue among equal keys (so a resumed search
            expands the boxes in the order the uninterrupted one would).
        best_w: float64 (3,), the incumbent, rad/s (a point of the ball).
        best: its objective value.
        pruned_upper: the largest bound of a discarded box (``-inf``: none).
        root_upper: the root box's bound.
        iterations: boxes expanded so far.
        bound_evaluations: bounds computed so far.
        objective_evaluations: objective values computed so far.
        unbounded_children: children queued with their parent's bound at a time limit.
        seconds: search time so far, s (all runs together).
        heuristic_seconds: time of the primal heuristics, s (first run).
        runs: how many runs the search took (1 for an uninterrupted one).
    """

    bound: np.ndarray
    half: np.ndarray
    centre: np.ndarray
    order: np.ndarray
    best_w: np.ndarray
    best: float
    pruned_upper: float
    root_upper: float
    iterations: int
    bound_evaluations: int
    objective_evaluations: int
    unbounded_children: int
    seconds: float
    heuristic_seconds: float
    runs: int = 1
    key: dict = field(default_factory=dict)

    @property
    def n_open(self) -> int:
        """Open boxes (K)."""
        return int(self.bound.shape[0])


def search_key(problem: Problem, config: Any) -> dict:
    """The identity of a search: ``{"window": sha256 hex, "settings": {...}}``.

    Args:
        problem: the window (its bearings (N, 3) and times (N,), float64; the camera;
            ``n_total``; ``t_offset``, s).
        config: a :class:`~cm_bnb_ros.core.search.bnb.BnBConfig` (the fields of
            ``_KEY_SETTINGS``).
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(problem.bearings, np.float64).tobytes())
    h.update(np.ascontiguousarray(problem.t, np.float64).tobytes())
    cam = problem.camera
    h.update(repr((float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy), int(cam.width),
                   int(cam.height), tuple(float(d) for d in cam.dist), int(problem.n_total),
                   float(problem.t_offset))).encode())
    settings = {}
    for name in _KEY_SETTINGS:
        v = getattr(config, name)
        settings[name] = v if isinstance(v, (bool, str)) else (int(v) if isinstance(v, int)
                                                               else float(v))
    return {"window": h.hexdigest(), "settings": settings}


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def save_checkpoint(path: str | os.PathLike, state: SearchState) -> None:
    """Write ``state`` to ``path`` (replacing it atomically; see the module docstring).

    Raises:
        InputError: the file cannot be written (its path and the system's reason).
    """
    path = Path(path)
    meta = {"format": CHECKPOINT_FORMAT, "key": state.key, "best": state.best,
            "pruned_upper": _finite_or_none(state.pruned_upper),
            "root_upper": _finite_or_none(state.root_upper), "iterations": state.iterations,
            "bound_evaluations": state.bound_evaluations,
            "objective_evaluations": state.objective_evaluations,
            "unbounded_children": state.unbounded_children, "seconds": state.seconds,
            "heuristic_seconds": state.heuristic_seconds, "runs": state.runs}
    tmp = path.with_name(path.name + ".part")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, bound=np.ascontiguousarray(state.bound, np.float64),
                     half=np.ascontiguousarray(state.half, np.float64),
                     centre=np.ascontiguousarray(state.centre, np.float64).reshape(-1, 3),
                     order=np.ascontiguousarray(state.order, np.int64),
                     best_w=np.asarray(state.best_w, np.float64).reshape(3),
                     meta=np.array(json.dumps(meta, allow_nan=False)))
        os.replace(tmp, path)
    except OSError as e:
        raise InputError(f"{path}: cannot write the checkpoint: {e.strerror or e}") from None


def load_checkpoint(path: str | os.PathLike, problem: Problem, config: Any) -> SearchState:
    """Read a checkpoint made by :func:`save_checkpoint` for this window and these settings.

    Args:
        path: the ``.npz`` file.
        problem, config: the search to resume (:func:`search_key` must match the file's).

    Returns:
        The :class:`SearchState` (its ``runs`` counts the runs so far).

    Raises:
        InputError: the file is missing, not a checkpoint, damaged, or was made for another
            window or other settings (the message names the settings that differ).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            missing = {"bound", "half", "centre", "order", "best_w", "meta"} - names
            if missing:
                raise InputError(f"{path}: not a cm-bnb checkpoint (no {', '.join(sorted(missing))})")
            meta = json.loads(str(z["meta"]))
            bound, half = np.asarray(z["bound"], np.float64), np.asarray(z["half"], np.float64)
            centre, best_w = np.asarray(z["centre"], np.float64), np.asarray(z["best_w"], np.float64)
            order = np.asarray(z["order"])
    except FileNotFoundError:
        raise InputError(f"{path}: no such checkpoint file") from None
    except (OSError, ValueError, zipfile.BadZipFile, KeyError, EOFError) as e:
        raise InputError(f"{path}: not a readable cm-bnb checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else None
        raise InputError(f"{path}: not a cm-bnb checkpoint of format {CHECKPOINT_FORMAT} "
                         f"(format {got!r})")
    k = bound.shape[0]
    if (bound.shape != (k,) or half.shape != (k,) or centre.shape != (k, 3) or order.shape != (k,)
            or order.dtype.kind not in "iu"
            or best_w.shape != (3,) or not np.all(np.isfinite(centre))
            or not np.all(half > 0) or np.isnan(bound).any() or not np.all(np.isfinite(best_w))):
        raise InputError(f"{path}: damaged checkpoint (its boxes' arrays are inconsistent)")
    want = search_key(problem, config)
    have = meta.get("key", {})
    if have.get("window") != want["window"]:
        raise InputError(f"{path}: this checkpoint was made for another window (events, camera "
                         "or reference time differ): resume it with the same events file, "
                         "camera options, --max-events/--seed and --t-ref")
    diff = [f"{name} {have.get('settings', {}).get(name)!r} (now {value!r})"
            for name, value in want["settings"].items()
            if have.get("settings", {}).get(name) != value]
    if diff:
        raise InputError(f"{path}: this checkpoint was made with other settings: "
                         f"{'; '.join(diff)}; resume with the settings it was made with")

    def num(name: str, default: float = -math.inf) -> float:
        v = meta.get(name)
        return default if v is None else float(v)

    try:
        return SearchState(
            bound=bound, half=half, centre=centre, order=order.astype(np.int64), best_w=best_w,
            best=float(meta["best"]),
            pruned_upper=num("pruned_upper"), root_upper=num("root_upper", math.inf),
            iterations=int(meta["iterations"]), bound_evaluations=int(meta["bound_evaluations"]),
            objective_evaluations=int(meta["objective_evaluations"]),
            unbounded_children=int(meta["unbounded_children"]), seconds=float(meta["seconds"]),
            heuristic_seconds=float(meta["heuristic_seconds"]), runs=int(meta["runs"]),
            key=want)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{path}: damaged checkpoint (meta: {type(e).__name__}: {e})") from None
