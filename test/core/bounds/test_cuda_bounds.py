"""Tests of cm_bnb_ros.core.bounds.cuda (the CUDA path of CMBnB1) and cm_bnb_ros.core.bounds.device.

The CUDA kernels run under numba's CUDA simulator, which must be switched on before numba is
imported: those tests (marked slow) run this file as a script in a subprocess with
``NUMBA_ENABLE_CUDASIM=1`` (``python test_cuda_bounds.py MODE OUT.npz``), which saves the
device's results; the test compares them in this process with the CPU's
(:class:`~cm_bnb_ros.core.bounds.continuous.ContinuousBounder` plain and mass-coupled,
:class:`~cm_bnb_ros.core.bounds.taylor.TaylorBounder`, the knapsack ``_knapsack_sos``,
:class:`~cm_bnb_ros.core.search.engine.ContinuousEngine` and
:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` with its CPU engine) on the same small windows
(32x24 pixels, 40-150 events). The other tests run without the simulator: the device
checks, the settings' checks, the kernel profile, the device's event expansion and the
second-order threshold.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # test/: bound_cases

from bound_cases import CAM, bnb_config, make_problem  # noqa: E402

from cm_bnb_ros.core.bounds import device  # noqa: E402
from cm_bnb_ros.core.model.problem import Problem  # noqa: E402
from cm_bnb_ros.core.model.synthetic import synthetic_events  # noqa: E402
from cm_bnb_ros.errors import ConfigError, InputError  # noqa: E402

#: Boxes of the bound comparison: half-widths (rad/s) from a point to one whose cones reach
#: behind the camera (trivial bound), so every block side of the auto rule appears.
HALVES = np.array([0.0, 1e-3, 0.01, 0.05, 0.1, 0.3, 0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 12.0, 20.0,
                   30.0, 300.0])
SIM_LAUNCH = dict(batch=16, threads=1, max_blocks=1)  # the simulator runs Python threads


def _bound_windows() -> list[Problem]:
    """The windows of the bound comparison: start and middle reference times, 40-150 events."""
    return [make_problem(3, 80, (1.0, -2.0, 0.5)), make_problem(7, 150, (-4.0, 3.0, 8.0), "middle"),
            make_problem(11, 40, (0.0, 0.0, 0.0))]


def _boxes(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-6.0, 6.0, (HALVES.size, 3))


def _bnb_window() -> Problem:
    t, x, y, _ = synthetic_events(CAM, (3.0, -2.0, 1.0), 40, 0.01, n_segments=2,
                                  noise_fraction=0.0, seed=3)
    return Problem.from_events(t, x, y, CAM, t_ref="middle")


def _radius_sets(n: int) -> np.ndarray:
    """float64 (60, n) disc radii (pixels) around the block rule's thresholds (1.5 and the
    powers of two), ties and exact thresholds included."""
    rng = np.random.default_rng(n)
    near = np.array([1.5, 2.0, 4.0, 8.0, 16.0, 32.0])
    r = near[rng.integers(0, near.size, (60, n))] * (1.0 + rng.uniform(-0.06, 0.06, (60, n)))
    r[:10] = near[rng.integers(0, near.size, (10, 1))]  # every radius exactly a threshold
    r[10:20] = rng.uniform(0.0, 50.0, (10, n))
    return r


# the default bounds (mass-coupled, second-order with taylor_radius 2), on both devices
BNB_DEFAULT = dict(r_max=4.0, tol=0.0, rel_tol=0.3, objective="continuous", multistart=False)


def _coupled_windows() -> list[Problem]:
    """The windows of the coupled bounds' comparison: 60 and 50 events, start and middle."""
    return [make_problem(3, 60, (1.0, -2.0, 0.5)), make_problem(7, 50, (-4.0, 3.0, 8.0), "middle")]


#: Half-widths (rad/s) of the mass-coupled comparison: a point, boxes with single pixels and
#: blocks, cones behind the camera for some events (A1'') and, on the middle window, for all.
MASS_HALVES = np.array([0.0, 0.01, 0.3, 2.0, 8.0, 20.0, 30.0, 300.0, 1e5])
#: Half-widths (rad/s) of the second-order comparison; the last box's cones reach pi/2.
TAYLOR_HALVES = np.array([0.0, 1e-4, 1e-3, 0.01, 0.05, 0.2, 300.0])
#: Half-widths of the engine comparison, in units of its second-order threshold: the
#: second-order bound alone (<= 0.25), both (<= 1) and the per-event bound alone.
ENGINE_FRACTIONS = np.array([0.0, 0.1, 0.25, 0.2501, 0.6, 1.0, 1.0001, 3.0])


def _engine_boxes(half: float) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of the engine comparison (``half``: its threshold, rad/s): random centres, and
    one far centre whose cones reach behind the camera (second-order bound inf) at 0.1."""
    rng = np.random.default_rng(5)
    c = rng.uniform(-6.0, 6.0, (ENGINE_FRACTIONS.size + 1, 3))
    c[-1] = (400.0, 0.0, 0.0)
    return c, np.append(ENGINE_FRACTIONS, 0.1) * half


def _batch_boxes() -> tuple[np.ndarray, np.ndarray]:
    """20 boxes (centres (20, 3), halves (20,), rad/s) of the batch-interface check."""
    rng = np.random.default_rng(4)
    return rng.uniform(-3.0, 3.0, (20, 3)), rng.choice([0.001, 0.01, 0.3], 20)


def _n_bad(p: Problem, c: np.ndarray, h: float) -> int:
    """How many events' cones reach behind the camera over the box ``c + [-h, h]^3``."""
    from cm_bnb_ros.core.bounds.geometry import _disc_of

    cam = p.camera
    return sum(not _disc_of(*b, t, *c, math.sqrt(3.0) * h, cam.fx, cam.fy, cam.cx, cam.cy)[0]
               for b, t in zip(p.bearings, p.t))


def _cell_pixels(s: int) -> np.ndarray:
    """float64 (cells,): the pixels of each ``s x s`` block of the 32 x 24 image, row-major
    (the edge blocks are cut by the image)."""
    bx = np.minimum(s, 32 - s * np.arange((32 + s - 1) // s))
    by = np.minimum(s, 24 - s * np.arange((24 + s - 1) // s))
    return np.outer(by, bx).reshape(-1).astype(np.float64)


def _knapsack_rows() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell values (rows, 32 * 24), block sides and budgets of the knapsack comparison:
    random values, ties, values a relative 1e-10 apart (several levels), one cell, a budget
    that does not bind, an empty row, 4x4 blocks and 5x5 blocks (cut at the edges)."""
    rng = np.random.default_rng(9)
    p = 32 * 24
    rows = np.zeros((9, p))
    rows[0] = rng.uniform(0.0, 1.0, p) * (rng.uniform(size=p) < 0.4)
    rows[1] = rng.choice([0.0, 0.25, 0.5, 0.5, 1.0], p)
    rows[2] = 1.0 + 1e-10 * rng.integers(0, 50, p)
    rows[3, 100] = 2.0
    rows[4] = rng.uniform(0.0, 1.0, p)
    rows[6, :48] = rng.uniform(0.0, 3.0, 48)  # (8 x 6 blocks of 4 x 4)
    rows[7, :48] = rng.choice([1.0, 2.0], 48)
    rows[8, :35] = rng.uniform(0.0, 3.0, 35)  # (7 x 5 blocks of up to 5 x 5)
    sblk = np.array([1, 1, 1, 1, 1, 1, 4, 4, 5])
    mass = np.array([np.sum(_cell_pixels(s) * r[:_cell_pixels(s).size]) for r, s in zip(rows, sblk)])
    budget = mass * np.array([0.5, 0.3, 0.37, 0.4, 2.0, 1.0, 0.6, 0.45, 0.5])
    return rows, sblk, budget


# ----------------------------------------------------------------- simulator side (script)
def _sim_bounds(out: str) -> None:
    from cm_bnb_ros.core.bounds.cuda import CudaConfig, CudaContinuousBounder

    res = {}
    for w, p in enumerate(_bound_windows()):
        for block in ("auto", 1, 4):
            b = CudaContinuousBounder(p, block=block, config=CudaConfig(**SIM_LAUNCH), mass=False)
            parts = b.parts_many(_boxes(w), HALVES)
            for name, a in zip(("upper", "sos", "mean_lo", "block"), parts):
                res[f"{w}_{block}_{name}"] = a
        res[f"{w}_values"] = b.contrast_many(_boxes(w)[:5])
        try:  # flat centres, 3 per box, are refused, not reshaped
            b.parts_many(_boxes(w).reshape(-1), HALVES)
            res[f"{w}_flat_refused"] = np.array("accepted")
        except InputError as e:
            res[f"{w}_flat_refused"] = np.array(str(e))
        res[f"{w}_evaluations"] = np.array([b.evaluations, b.values])
    # the plan kernel alone: block sides from radius brackets made here
    from cm_bnb_ros.core.bounds._cuda_kernels import _block_thresholds, _kernels

    k = _kernels(1)
    thr, pw, _ = _block_thresholds("auto", 1.5, CAM.width, CAM.height)
    for n in range(1, 9):
        r = _radius_sets(n)
        cnt = np.zeros((r.shape[0], thr.size + 1), np.int32)
        bmax = np.full(cnt.shape, -np.inf)
        bmin = np.full(cnt.shape, np.inf)
        for m in range(r.shape[0]):
            for ri in r[m]:
                j = int(np.sum(thr < ri))
                cnt[m, j] += 1
                bmax[m, j] = max(bmax[m, j], ri)
                bmin[m, j] = min(bmin[m, j], ri)
        # plain (no bad events), and mass-coupled with 0-2 more events bad (not bracketed)
        nbad = np.arange(r.shape[0], dtype=np.int32) % 3
        for mode, n_all, bad in (("plan", n, np.zeros_like(nbad)), ("mass_plan", n + nbad, nbad)):
            sblk = k.cuda.device_array(r.shape[0], np.int64)
            for m in range(r.shape[0]):  # one launch per row: n_all differs
                k.plan[1, 1](1, int(np.broadcast_to(n_all, nbad.shape)[m]), int(mode != "plan"),
                             k.cuda.to_device(thr), k.cuda.to_device(pw), 0, k.cuda.to_device(cnt[m:m + 1]),
                             k.cuda.to_device(bmax[m:m + 1]), k.cuda.to_device(bmin[m:m + 1]),
                             k.cuda.to_device(bad[m:m + 1]), sblk[m:m + 1])
            res[f"{mode}_{n}"] = sblk.copy_to_host()
    # a box whose events are all bad: trivial in both modes
    sblk = k.cuda.device_array(2, np.int64)
    for m, mass in enumerate((0, 1)):
        k.plan[1, 1](1, 3, mass, k.cuda.to_device(thr), k.cuda.to_device(pw), 0,
                     k.cuda.to_device(np.zeros((1, thr.size + 1), np.int32)),
                     k.cuda.to_device(np.full((1, thr.size + 1), -np.inf)),
                     k.cuda.to_device(np.full((1, thr.size + 1), np.inf)),
                     k.cuda.to_device(np.array([3], np.int32)), sblk[m:m + 1])
    res["plan_all_bad"] = sblk.copy_to_host()
    np.savez(out, **res)


def _sim_coupled(out: str) -> None:
    from cm_bnb_ros.core.bounds._cuda_kernels import _kernels
    from cm_bnb_ros.core.bounds.cuda import (CudaConfig, CudaContinuousBounder, CudaEngine,
                                             CudaTaylorBounder)

    launch = CudaConfig(**SIM_LAUNCH)
    res = {}
    for w, p in enumerate(_coupled_windows()):
        rng = np.random.default_rng(w)
        for block in ("auto", 4):
            b = CudaContinuousBounder(p, block=block, config=launch)
            parts = b.parts_many(rng.uniform(-6.0, 6.0, (MASS_HALVES.size, 3)), MASS_HALVES)
            for name, a in zip(("upper", "sos", "mean_lo", "block"), parts):
                res[f"{w}_{block}_{name}"] = a
        t = CudaTaylorBounder(p, config=launch)
        res[f"{w}_taylor"] = t.upper_many(rng.uniform(-6.0, 6.0, (TAYLOR_HALVES.size, 3)), TAYLOR_HALVES)
        res[f"{w}_taylor_evaluations"] = np.array(t.evaluations)
        e = CudaEngine(p, bnb_config(**BNB_DEFAULT), cuda_config=launch)
        res[f"{w}_engine_half"] = np.array(e._taylor_half)
        res[f"{w}_engine"] = e.upper_many(*_engine_boxes(e._taylor_half))
        res[f"{w}_engine_evaluations"] = np.array(e.evaluations)
    # the CPU's batch interface: one launch per 16 boxes, stop read before each
    p = _coupled_windows()[0]
    boxes, halves = _batch_boxes()
    for name, bounder in (("mass", CudaContinuousBounder(p, config=launch)),
                          ("taylor", CudaTaylorBounder(p, config=launch))):
        answers = iter([False, True])
        res[f"batch_{name}"] = bounder.upper_batch(boxes, halves, threads=2, stop=lambda: next(answers))
    res["batch_block"] = CudaContinuousBounder(p, config=launch).parts_batch(
        boxes, halves, stop=iter([False, True]).__next__).block
    # bad input and settings, each refused with its own message
    calls = {"flat": lambda: CudaTaylorBounder(p, config=launch).upper_many(np.zeros(3), [0.1]),
             "threads": lambda: CudaContinuousBounder(p, config=launch).parts_batch(np.zeros((1, 3)), [0.1],
                                                                                    threads=0),
             "negative": lambda: CudaEngine(p, bnb_config(**BNB_DEFAULT), cuda_config=launch).upper_many(
                 np.zeros((1, 3)), [-0.1]),
             "mass_truncated": lambda: CudaContinuousBounder(
                 p, config=CudaConfig(**SIM_LAUNCH, profile="truncated")),
             "taylor_truncated": lambda: CudaTaylorBounder(
                 p, config=CudaConfig(**SIM_LAUNCH, profile="truncated"))}
    for name, call in calls.items():
        try:
            call()
            res[f"refused_{name}"] = np.array("accepted")
        except (InputError, ConfigError) as e:
            res[f"refused_{name}"] = np.array(f"{type(e).__name__}: {e}")
    # the plain bound keeps the truncated profile
    res["plain_truncated"] = CudaContinuousBounder(p, config=CudaConfig(**SIM_LAUNCH, profile="truncated"),
                                                   mass=False).upper_many(np.zeros((1, 3)), [0.1])
    # the per-box reduction alone (4 threads: shared bins and trees): sums, max, knapsack
    rows, sblk, budget = _knapsack_rows()
    k = _kernels(4)
    nb = rows.shape[0]
    sos, hmax, knap = (k.cuda.device_array(nb) for _ in range(3))
    img = k.cuda.to_device(rows.reshape(-1).copy())
    k.reduce_bound[2, 4](nb, 32, 24, 1, k.cuda.to_device(sblk), img, k.cuda.to_device(budget), sos, hmax,
                         knap)
    for name, arr in (("knap", knap), ("knap_sos", sos), ("knap_hmax", hmax)):
        res[name] = arr.copy_to_host()
    res["knap_cleared"] = img.copy_to_host()
    np.savez(out, **res)


def _sim_bnb(out: str) -> None:
    from functools import partial

    from cm_bnb_ros.core.bounds.cuda import CudaConfig, CudaEngine
    from cm_bnb_ros.core.search.bnb import solve_bnb

    cuda = CudaConfig(batch=128, threads=1, max_blocks=1)
    # the default bounds' search only: the plain bound is compared box by box in
    # test_simulated_bounds_equal_the_cpu_bounds_never_below (a second simulated search
    # doubled this test's ~2 min)
    r = solve_bnb(_bnb_window(), bnb_config(**BNB_DEFAULT),
                  engine=partial(CudaEngine, cuda_config=cuda))
    np.savez(out, device_name=device.cuda_device_name(), omega=r.omega, contrast=r.contrast,
             upper=r.upper_bound, gap=r.gap, status=str(r.status), iterations=r.iterations,
             evaluations=r.bound_evaluations, method=r.method, objective=r.objective,
             steps=r.extra["steps"], profile=r.extra["profile"],
             extra_keys=np.array(sorted(r.extra)))


def _run_sim(mode: str, tmp_path: Path) -> dict:
    out = tmp_path / f"{mode}.npz"
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    done = subprocess.run([sys.executable, __file__, mode, str(out)], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


# ------------------------------------------------------------------ simulator tests
@pytest.mark.slow
def test_simulated_bounds_equal_the_cpu_bounds_never_below(tmp_path):
    from cm_bnb_ros.core.bounds.continuous import ContinuousBounder
    from cm_bnb_ros.core.model.images import continuous_contrast

    got = _run_sim("bounds", tmp_path)
    blocks_seen = set()
    for w, p in enumerate(_bound_windows()):
        boxes = _boxes(w)
        for block in ("auto", 1, 4):
            cpu = ContinuousBounder(p, block=block, mass=False)
            want = [cpu.parts(c, h) for c, h in zip(boxes, HALVES)]
            up = got[f"{w}_{block}_upper"]
            for m, pc in enumerate(want):
                scale = max(1.0, abs(pc.upper), abs(pc.sos) / CAM.n_pixels)
                assert up[m] >= pc.upper - 1e-9 * scale, (w, block, HALVES[m])
                assert up[m] <= pc.upper + 1e-9 * scale, (w, block, HALVES[m])
                assert got[f"{w}_{block}_block"][m] == pc.block, (w, block, HALVES[m])
                assert got[f"{w}_{block}_mean_lo"][m] == pytest.approx(pc.mean_lo, rel=1e-9, abs=1e-12)
                assert got[f"{w}_{block}_sos"][m] == pytest.approx(pc.sos, rel=1e-9, abs=1e-12)
            if block == "auto":
                blocks_seen |= {pc.block for pc in want}
        # a point box is the contrast itself (A2), the device's values are the CPU's
        assert got[f"{w}_auto_upper"][0] == pytest.approx(continuous_contrast(p, boxes[0]), rel=1e-6)
        want_v = [continuous_contrast(p, c) for c in boxes[:5]]
        np.testing.assert_allclose(got[f"{w}_values"], want_v, rtol=1e-12, atol=1e-15)
        assert list(got[f"{w}_evaluations"]) == [HALVES.size, 5]
        assert "finite centres (M, 3)" in str(got[f"{w}_flat_refused"])
    assert {0, 1, 2, 4, 8} <= blocks_seen  # trivial, pixels and several block sides compared
    # the device's block rule is _auto_block of numpy's median (sides >= 32 bound alike here)
    from cm_bnb_ros.core.bounds.geometry import _auto_block

    for n in range(1, 9):
        want = [min(_auto_block(float(np.median(r)), 1.5), 32) for r in _radius_sets(n)]
        assert list(got[f"plan_{n}"]) == want, n
        assert list(got[f"mass_plan_{n}"]) == want, n  # the median of the good events' radii
    assert list(got["plan_all_bad"]) == [0, 0]


@pytest.mark.slow
def test_simulated_coupled_bounds_equal_the_cpu_bounds(tmp_path):
    from cm_bnb_ros.core.bounds.continuous import _KNAPSACK_BINS, ContinuousBounder, _knapsack_sos
    from cm_bnb_ros.core.bounds.taylor import TaylorBounder
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    got = _run_sim("coupled", tmp_path)
    seen = set()
    for w, p in enumerate(_coupled_windows()):
        rng = np.random.default_rng(w)
        # the mass-coupled bound (A1', A1''): the same pieces as the CPU's, box by box
        for block in ("auto", 4):
            cpu = ContinuousBounder(p, block=block)
            boxes = rng.uniform(-6.0, 6.0, (MASS_HALVES.size, 3))
            for m, (c, h) in enumerate(zip(boxes, MASS_HALVES)):
                pc = cpu.parts(c, h)
                scale = max(abs(pc.upper), pc.sos / CAM.n_pixels)
                assert abs(got[f"{w}_{block}_upper"][m] - pc.upper) <= 1e-12 * scale, (w, block, h)
                assert got[f"{w}_{block}_sos"][m] == pytest.approx(pc.sos, rel=1e-12, abs=1e-15)
                assert got[f"{w}_{block}_mean_lo"][m] == pytest.approx(pc.mean_lo, rel=1e-12, abs=1e-15)
                assert got[f"{w}_{block}_block"][m] == pc.block, (w, block, h)
                n_bad = _n_bad(p, c, h)
                seen.add(("none" if n_bad == p.n_events else "some" if n_bad else "no") + "-bad")
                # the plain bound of the same box is looser: the coupling is in effect
                if 0 < h < 1e4:
                    plain = ContinuousBounder(p, block=block, mass=False).upper(c, h)
                    seen.add("tighter" if got[f"{w}_{block}_upper"][m] < plain - 1e-12 * scale else "")
        # the second-order bound
        cpu_t = TaylorBounder(p)
        boxes = rng.uniform(-6.0, 6.0, (TAYLOR_HALVES.size, 3))
        want = np.array([cpu_t.upper(c, h) for c, h in zip(boxes, TAYLOR_HALVES)])
        assert np.all(np.isfinite(want[:-1])) and want[-1] == math.inf  # the last reaches pi/2
        np.testing.assert_allclose(got[f"{w}_taylor"][:-1], want[:-1], rtol=1e-12, atol=0)
        assert got[f"{w}_taylor"][-1] == math.inf
        assert int(got[f"{w}_taylor_evaluations"]) == TAYLOR_HALVES.size
        # the engine: ContinuousEngine.upper's combination, box by box
        cfg = bnb_config(**BNB_DEFAULT)
        eng = ContinuousEngine(p, cfg)
        assert float(got[f"{w}_engine_half"]) == eng._taylor_half > 0
        c, h = _engine_boxes(eng._taylor_half)
        want = np.array([eng.upper(None, ci, float(hi)) for ci, hi in zip(c, h)])
        assert np.all(np.isfinite(want))
        np.testing.assert_allclose(got[f"{w}_engine"], want, rtol=1e-12, atol=0)
        assert int(got[f"{w}_engine_evaluations"]) == eng.evaluations
        # the regimes met: second-order alone, both (one where it is inf), per-event alone
        th = eng._taylor_half
        finite = np.array([math.isfinite(cpu_t.upper(ci, float(hi))) for ci, hi in zip(c, h)])
        alone = (h <= 0.25 * th) & finite
        both = (h <= th) & ~alone
        assert np.sum(alone) >= 3 and np.sum(both) >= 3 and np.sum(h > th) >= 2
        assert not finite[-1] and both[-1]
        assert int(got[f"{w}_engine_evaluations"]) == np.sum(h <= th) + np.sum(~alone)
    assert {"no-bad", "some-bad", "none-bad", "tighter"} <= seen
    # the batch interface: the first launch's 16 boxes bounded, the other 4 not (stop)
    p = _coupled_windows()[0]
    boxes, halves = _batch_boxes()
    for name, cpu in (("mass", ContinuousBounder(p)), ("taylor", TaylorBounder(p))):
        want = cpu.upper_batch(boxes[:16], halves[:16])
        np.testing.assert_allclose(got[f"batch_{name}"][:16], want, rtol=1e-12, atol=0)
        assert np.all(np.isnan(got[f"batch_{name}"][16:]))
    assert np.all(got["batch_block"][:16] >= 1) and list(got["batch_block"][16:]) == [-1] * 4
    # bad input and settings
    assert "threads must be an integer >= 1; got 0" in str(got["refused_threads"])
    assert "finite centres (M, 3)" in str(got["refused_flat"])
    assert "half-widths (M,) >= 0" in str(got["refused_negative"])
    for name in ("mass", "taylor"):
        text = str(got[f"refused_{name}_truncated"])
        assert text.startswith("ConfigError") and "must be c1" in text and "'truncated'" in text, text
    assert "mass-coupled" in str(got["refused_mass_truncated"])
    assert "second-order" in str(got["refused_taylor_truncated"])
    assert np.isfinite(got["plain_truncated"][0])
    # the per-box reduction: the CPU's plain sum, maximum and knapsack, rows cleared
    rows, sblk, budget = _knapsack_rows()
    bins = (np.empty(_KNAPSACK_BINS), np.empty(_KNAPSACK_BINS))
    for m, (r, s, b) in enumerate(zip(rows, sblk, budget)):
        npix = _cell_pixels(int(s))
        cells = r[:npix.size]
        want = _knapsack_sos(r.copy(), 32, 24, int(s), b * (1.0 + 1e-12), *bins, np.empty(r.size),
                             np.empty(r.size))
        assert got["knap"][m] == pytest.approx(want, rel=1e-12, abs=1e-15), m
        assert got["knap_sos"][m] == pytest.approx(np.sum(npix * cells ** 2), rel=1e-12, abs=0)
        assert got["knap_hmax"][m] == np.max(r)
    assert list(got["knap"][4:6]) == [-1.0, 0.0]  # a budget that does not bind; an empty row
    assert np.all(got["knap"][[0, 1, 2, 3, 6, 7, 8]] > 0)
    assert not np.any(got["knap_cleared"])


@pytest.mark.slow
def test_simulated_bnb_certifies_the_cpu_optimum(tmp_path):
    from cm_bnb_ros.core.search.bnb import solve_bnb
    from cm_bnb_ros.core.model.images import continuous_contrast

    p = _bnb_window()
    sim = _run_sim("bnb", tmp_path)
    assert str(sim["device_name"]) == "simulator"
    cfg = bnb_config(**BNB_DEFAULT)
    _check_same_search(p, cfg, solve_bnb(p, cfg), sim, continuous_contrast)


def _check_same_search(p, cfg, cpu, gpu: dict, continuous_contrast) -> None:
    """The device's search (``gpu``: its saved result) and the CPU's ``cpu`` certify the
    same optimum; on this window they expand the same boxes (the same bounds)."""
    assert str(gpu["status"]) == "optimal" == str(cpu.status)
    assert str(gpu["method"]) == "bnb-continuous" and str(gpu["objective"]) == "continuous"
    assert str(gpu["profile"]) == "c1"
    c, ub = float(gpu["contrast"]), float(gpu["upper"])
    # the contrast reported is the CPU's objective at the device's omega
    assert c == continuous_contrast(p, gpu["omega"])
    assert ub - c <= cfg.rel_tol * c and float(gpu["gap"]) == pytest.approx(ub - c)
    # each certificate holds for the other's point: the same optimum within the tolerance
    assert ub >= cpu.contrast - 1e-12 and cpu.upper_bound >= c - 1e-12
    assert abs(c - cpu.contrast) <= cfg.rel_tol * max(c, cpu.contrast)
    # on this window the batched search expands the boxes best-first does, and ends alike
    np.testing.assert_allclose(gpu["omega"], cpu.omega, atol=1e-12)
    assert int(gpu["iterations"]) == cpu.iterations
    assert int(gpu["evaluations"]) == cpu.bound_evaluations
    assert ub == pytest.approx(cpu.upper_bound, rel=1e-12)
    assert int(gpu["steps"]) < cpu.iterations  # several boxes per launch
    # the driver's keys (the CPU engine's less its pair-bound counters) and the device's own
    driver = set(cpu.extra) - {"pair_bounds", "pair_bounds_abandoned"}
    assert set(gpu["extra_keys"]) == driver | {"device", "launches", "steps", "profile"}


# --------------------------------------------------------------- tests without the device
def test_imports_nothing_of_cuda():
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    code = ("import sys, cm_bnb_ros.core.bounds.device; print('numba' in sys.modules); "
            "import cm_bnb_ros.core.bounds.cuda; "
            "print(sorted(m for m in sys.modules if m.startswith(('numba.cuda', 'numba_cuda'))))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env=env)
    assert done.returncode == 0, done.stderr
    # device (imported by the option parsers) imports no numba; cuda_bounds no numba.cuda
    assert done.stdout.split("\n")[:2] == ["False", "[]"]


def test_resolve_device_cpu_and_unknown_names():
    assert device.resolve_device("cpu") == "cpu"
    assert device.resolve_device(" CPU ") == "cpu"
    for bad in ("gpu", "", 1):
        with pytest.raises(ConfigError, match="must be one of cpu, cuda") as e:
            device.resolve_device(bad)
        assert e.value.key == "device"
        assert e.value.renamed({"device": "--device"}).startswith("--device must be one of")


@pytest.mark.skipif(device.simulated(), reason="the simulator is always available")
def test_resolve_device_cuda_here():
    if device._driver_error() is None and device._gpu_count()[0] > 0 and device._have_numba_cuda():
        assert device.resolve_device("cuda") == "cuda"
        return
    with pytest.raises(ConfigError, match="is cuda but") as e:
        device.resolve_device("cuda")
    assert e.value.key == "device"
    assert "use cpu" in str(e.value)
    if not device._have_numba_cuda():
        assert "numba-cuda package is not installed" in str(e.value)
    elif device._driver_error() is not None:
        assert "no NVIDIA driver was found" in str(e.value) and "libcuda" in str(e.value)


@pytest.mark.skipif(device.simulated(), reason="the simulator is always available")
def test_resolve_device_names_what_is_missing(monkeypatch):
    monkeypatch.setattr(device, "_have_numba_cuda", lambda: False)
    with pytest.raises(ConfigError, match="numba-cuda package is not installed: pip install"):
        device.resolve_device("cuda")
    monkeypatch.setattr(device, "_have_numba_cuda", lambda: True)
    monkeypatch.setattr(device, "_driver_error", lambda: "libcuda.so.1 cannot be loaded (x)")
    with pytest.raises(ConfigError, match="no NVIDIA driver was found: libcuda.so.1"):
        device.resolve_device("cuda")
    monkeypatch.setattr(device, "_driver_error", lambda: None)
    monkeypatch.setattr(device, "_gpu_count", lambda: (0, "the driver lists no CUDA device"))
    with pytest.raises(ConfigError, match="no GPU is usable: the driver lists no CUDA device"):
        device.resolve_device("cuda")
    monkeypatch.setattr(device, "_gpu_count", lambda: (1, ""))
    assert device.resolve_device("cuda") == "cuda"


@pytest.mark.skipif(device.simulated(), reason="the simulator is always available")
def test_cuda_solver_without_a_device_says_so(monkeypatch):
    from cm_bnb_ros.core.bounds.cuda import CudaContinuousBounder, CudaEngine
    from cm_bnb_ros.core.search.bnb import solve_bnb

    monkeypatch.setattr(device, "_have_numba_cuda", lambda: True)
    monkeypatch.setattr(device, "_driver_error", lambda: "libcuda.so.1 cannot be loaded (x)")
    p = make_problem(1, 30, (0, 0, 0))
    with pytest.raises(ConfigError, match="device is cuda but no NVIDIA driver"):
        CudaContinuousBounder(p)
    with pytest.raises(ConfigError, match="device is cuda but no NVIDIA driver"):
        solve_bnb(p, bnb_config(r_max=1.0, objective="continuous"), engine=CudaEngine)
    with pytest.raises(InputError, match="continuous objective only"):
        solve_bnb(p, bnb_config(r_max=1.0), engine=CudaEngine)


def test_cuda_config_checks():
    from cm_bnb_ros.core.bounds.cuda import CudaConfig

    assert CudaConfig().batch >= 1024 and CudaConfig().profile == "auto"
    for kw, key, text in ((dict(batch=4), "batch", "integer in"), (dict(threads=96), "threads",
                          "power of two"), (dict(threads=2048), "threads", "integer in"),
                          (dict(max_blocks=0), "max_blocks", "integer in"),
                          (dict(batch=True), "batch", "integer in"),
                          (dict(profile="box"), "profile", "'auto' or one of truncated, c1")):
        with pytest.raises(ConfigError, match=text) as e:
            CudaConfig(**kw)
        assert e.value.key == key


def test_kernel_profiles_and_the_cpu_kernel():
    from cm_bnb_ros.core.bounds._cuda_kernels import _g, _profile_args
    from cm_bnb_ros.core.bounds.cuda import kernel_profile
    from cm_bnb_ros.core.model.images import cut_gaussian

    d = np.array([0.0, 0.3, 1.0, 1.7, 2.5, 2.99])
    for sigma in (1.0, 1.7):
        c1 = [_g(float((x * sigma) ** 2), *_profile_args("c1", sigma, 3.0)) for x in d]
        np.testing.assert_allclose(c1, cut_gaussian(d * sigma, sigma), rtol=1e-13)
        tr = [_g(float((x * sigma) ** 2), *_profile_args("truncated", sigma, 3.0)) for x in d]
        np.testing.assert_allclose(tr, np.exp(-d ** 2 / 2) / (2 * math.pi * sigma ** 2), rtol=1e-13)
        assert _g(9.0 * sigma ** 2, *_profile_args("c1", sigma, 3.0)) == 0.0
    # the CPU objective (core.images) is the C1 cut Gaussian: the probe finds it
    assert kernel_profile(1.0, 3.0) == "c1"
    assert kernel_profile(1.5, 3.0) == "c1"


def _cuda_toolkit() -> str | None:
    """A CUDA toolkit folder with NVVM and ptxas (``CUDA_HOME``, else ``/usr/local/cuda*``),
    or None."""
    for home in [os.environ.get("CUDA_HOME")] + sorted(str(p) for p in Path("/usr/local").glob("cuda*")):
        if not home:
            continue
        root = Path(home)
        nvvm = [f for d in ("lib", "lib64", "nvvm/lib64") for f in (root / d).glob("libnvvm.so*")]
        if nvvm and (root / "bin" / "ptxas").exists():
            return home
    return None


@pytest.mark.skipif(_cuda_toolkit() is None, reason="no CUDA toolkit with NVVM and ptxas here")
def test_kernels_compile_to_ptx_and_assemble():
    # the simulator runs the kernels as Python: only NVVM types them as the GPU will
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    env["CUDA_HOME"] = _cuda_toolkit()
    script = Path(__file__).resolve().parents[3] / "bench" / "bench_gpu.py"
    done = subprocess.run([sys.executable, str(script), "--ptx", "90"], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    last = done.stdout.strip().splitlines()[-1]
    count = int(last.split()[0])
    assert count >= 10 and last.startswith(f"{count} of {count} compiled for sm_90"), last
    assert "FAILED" not in done.stdout and "without example arguments" not in done.stdout
    assert done.stdout.count("ptxas: Used") == count  # every kernel assembled


def test_device_event_expansion_is_the_cpus():
    from cm_bnb_ros.core.bounds._cuda_kernels import _expansion_of
    from cm_bnb_ros.core.bounds.taylor import _event_expansion

    rng = np.random.default_rng(2)
    p = make_problem(4, 60, (2.0, 1.0, -3.0), "middle")
    cam = CAM
    outcomes = set()
    for centre, half in ((rng.uniform(-8, 8, 3), 0.01), (rng.uniform(-8, 8, 3), 1.0), (np.zeros(3), 0.0),
                         (np.array([400.0, 0.0, 0.0]), 0.1), (np.zeros(3), 60.0)):
        sq3h = math.sqrt(3.0) * half
        for i in range(p.n_events):
            b = p.bearings[i]
            want = _event_expansion(p.bearings, i, p.t[i], *centre, sq3h, cam.fx, cam.fy, cam.cx, cam.cy)
            got = _expansion_of(b[0], b[1], b[2], p.t[i], *centre, sq3h, cam.fx, cam.fy, cam.cx, cam.cy)
            assert got == want, (i, centre, half)  # the same bits
            outcomes.add(bool(want[0]))
    assert outcomes == {True, False}  # cones in front and reaching pi/2 both compared


def test_taylor_half_is_the_cpu_engines():
    from cm_bnb_ros.core.bounds.cuda import taylor_half
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    for p in (make_problem(3, 60, (1.0, -2.0, 0.5)), make_problem(7, 50, (-4.0, 3.0, 8.0), "middle")):
        for radius, sigma in ((2.0, 1.0), (0.5, 1.5), (0.0, 1.0)):
            cfg = bnb_config(objective="continuous", r_max=4.0, taylor_radius=radius, sigma=sigma)
            want = ContinuousEngine(p, cfg)._taylor_half
            assert taylor_half(p, radius, sigma) == want
            assert (want > 0) == (radius > 0)


def test_device_bounder_refuses_a_bad_mass_flag():
    from cm_bnb_ros.core.bounds.cuda import CudaContinuousBounder

    with pytest.raises(InputError, match="mass must be True or False; got 'yes'"):
        CudaContinuousBounder(make_problem(1, 30, (0, 0, 0)), mass="yes")


# --------------------------------------------------------------------- script entry
if __name__ == "__main__":
    {"bounds": _sim_bounds, "coupled": _sim_coupled, "bnb": _sim_bnb}[sys.argv[1]](sys.argv[2])
