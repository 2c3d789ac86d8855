"""Where the certified solver's bounds run: ``"cpu"`` (the default, everywhere) or ``"cuda"``.

:func:`resolve_device` checks a requested device and says exactly what is missing when
``"cuda"`` cannot run: the numba-cuda package, the NVIDIA driver (``libcuda``), or a GPU.
Under numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1`` before numba is imported)
``"cuda"`` is always available: the kernels run, slowly, in Python (used by the tests).
:func:`cuda_device_name` names the card (for benchmarks). Nothing here imports numba.cuda
or touches the driver at import time, nor numba itself (the command line's option parsing
imports :data:`DEVICES` from here).
"""

from __future__ import annotations

import ctypes
import importlib.util
import sys

from cm_bnb_ros.errors import ConfigError

__all__ = ["DEVICES", "resolve_device", "cuda_device_name", "simulated"]

#: The devices a solve can run its bounds on.
DEVICES = ("cpu", "cuda")

_INSTALL = "pip install 'numba-cuda[cu13]' (or [cu12] for a CUDA 12 driver)"


def simulated() -> bool:
    """Whether numba's CUDA simulator is on (``NUMBA_ENABLE_CUDASIM=1``)."""
    from cm_bnb_ros._numba import numba

    return bool(numba.config.ENABLE_CUDASIM)


def _have_numba_cuda() -> bool:
    return importlib.util.find_spec("numba_cuda") is not None


def _driver_error() -> str | None:
    """Why the NVIDIA driver library cannot be loaded, or None when it can."""
    name = {"win32": "nvcuda.dll", "darwin": "libcuda.dylib"}.get(sys.platform, "libcuda.so.1")
    try:
        ctypes.CDLL(name)
    except OSError as e:
        return f"{name} cannot be loaded ({e})"
    return None


def _gpu_count() -> tuple[int, str]:
    """(number of CUDA GPUs numba sees, why none when 0)."""
    from numba import cuda

    if not cuda.is_available():
        return 0, str(cuda.cuda_error() or "the CUDA driver does not initialise")
    n = len(cuda.gpus)
    return n, "" if n else "the driver lists no CUDA device"


def resolve_device(name: str) -> str:
    """The device ``name`` names, once checked to be usable here.

    Args:
        name: ``"cpu"`` or ``"cuda"`` (case-insensitive, surrounding blanks ignored).

    Returns:
        ``"cpu"`` or ``"cuda"``.

    Raises:
        ConfigError: (key ``"device"``) an unknown name, or ``"cuda"`` on a machine where
            it cannot run; the message says which of numba-cuda, the driver or a GPU is
            missing.
    """
    dev = str(name).strip().lower() if isinstance(name, str) else name
    if dev not in DEVICES:
        raise ConfigError(f"must be one of {', '.join(DEVICES)}; got {name!r}", key="device")
    if dev == "cpu" or simulated():
        return dev
    if not _have_numba_cuda():
        raise ConfigError(f"is cuda but the numba-cuda package is not installed: {_INSTALL}; "
                          "or use cpu", key="device")
    why = _driver_error()
    if why is not None:
        raise ConfigError(f"is cuda but no NVIDIA driver was found: {why}; this machine has no "
                          "usable GPU: use cpu", key="device")
    n, why = _gpu_count()
    if n == 0:
        raise ConfigError(f"is cuda but no GPU is usable: {why}; use cpu", key="device")
    return dev


def cuda_device_name() -> str:
    """The name of the current CUDA device (``"simulator"`` under the simulator).

    Raises:
        ConfigError: no usable CUDA device (see :func:`resolve_device`).
    """
    resolve_device("cuda")
    if simulated():
        return "simulator"
    from numba import cuda

    dev = cuda.get_current_device()
    name = dev.name.decode() if isinstance(dev.name, bytes) else str(dev.name)
    return f"{name} (compute capability {dev.compute_capability[0]}.{dev.compute_capability[1]})"
