"""Tests of cm_bnb_ros.core.bounds.cuda (the CUDA path of CMBnB1) and cm_bnb_ros.core.bounds.device.

The CUDA kernels run under numba's CUDA simulator, which must be switched on before numba is
imported: those tests (marked slow) run this file as a script in a subprocess with
``NUMBA_ENABLE_CUDASIM=1`` (``python test_cuda_bounds.py MODE OUT.npz``), which saves the
device's results; the test compares them in this process with the CPU's
(:class:`~cm_bnb_ros.core.bounds.continuous.ContinuousBounder`,
:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` with its CPU engine) on the same small windows
(32x24 pixels, 40-150 events). The other tests run without the simulator: the device
checks, the settings' checks and the kernel profile.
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


# the device runs the plain per-event bound only: the CPU search it is compared with does too
BNB_CONFIG = dict(r_max=4.0, tol=0.0, rel_tol=0.3, objective="continuous", multistart=False,
                  mass_bound=False, taylor_radius=0.0)


# ----------------------------------------------------------------- simulator side (script)
def _sim_bounds(out: str) -> None:
    from cm_bnb_ros.core.bounds.cuda import CudaConfig, CudaContinuousBounder

    res = {}
    for w, p in enumerate(_bound_windows()):
        for block in ("auto", 1, 4):
            b = CudaContinuousBounder(p, block=block, config=CudaConfig(**SIM_LAUNCH))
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
        sblk = k.cuda.device_array(r.shape[0], np.int64)
        k.plan[1, 1](r.shape[0], n, k.cuda.to_device(thr), k.cuda.to_device(pw), 0, k.cuda.to_device(cnt),
                     k.cuda.to_device(bmax), k.cuda.to_device(bmin),
                     k.cuda.to_device(np.zeros(r.shape[0], np.int32)), sblk)
        res[f"plan_{n}"] = sblk.copy_to_host()
    np.savez(out, **res)


def _sim_bnb(out: str) -> None:
    from functools import partial

    from cm_bnb_ros.core.bounds.cuda import CudaConfig, CudaEngine
    from cm_bnb_ros.core.search.bnb import solve_bnb

    cuda = CudaConfig(batch=128, threads=1, max_blocks=1)
    r = solve_bnb(_bnb_window(), bnb_config(**BNB_CONFIG), engine=partial(CudaEngine, cuda_config=cuda))
    np.savez(out, omega=r.omega, contrast=r.contrast, upper=r.upper_bound, gap=r.gap,
             status=str(r.status), iterations=r.iterations, evaluations=r.bound_evaluations,
             method=r.method, objective=r.objective, steps=r.extra["steps"],
             profile=r.extra["profile"], device_name=device.cuda_device_name(),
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


@pytest.mark.slow
def test_simulated_bnb_certifies_the_cpu_optimum(tmp_path):
    from cm_bnb_ros.core.search.bnb import solve_bnb
    from cm_bnb_ros.core.model.images import continuous_contrast

    p = _bnb_window()
    cfg = bnb_config(**BNB_CONFIG)
    cpu = solve_bnb(p, cfg)
    gpu = _run_sim("bnb", tmp_path)
    assert str(gpu["device_name"]) == "simulator"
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
    assert ub == pytest.approx(cpu.upper_bound, rel=1e-9)
    assert int(gpu["steps"]) < cpu.iterations  # several boxes per launch
    # the driver's keys and the device's own
    assert set(gpu["extra_keys"]) == {"objective_evaluations", "queue_size", "root_upper_bound",
                                      "heuristic_seconds", "rel_gap", "unbounded_children",
                                      "certified_radius", "device", "launches", "steps",
                                      "profile"}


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


# --------------------------------------------------------------------- script entry
if __name__ == "__main__":
    {"bounds": _sim_bounds, "bnb": _sim_bnb}[sys.argv[1]](sys.argv[2])
