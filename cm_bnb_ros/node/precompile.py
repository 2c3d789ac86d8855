"""Compile the node's kernels into numba's cache ahead of its first start.

    python -m cm_bnb_ros.node.precompile [--params-file YAML ...] [--quiet]

Runs, in this process, the warm-ups the node runs when it starts (its decoders' and
window cutter's, then each solver worker's: the first solve's settings and the global
search's, on the configured camera) for the configuration that the parameters files give
(none: the node's defaults), so that the kernels they compile land in the cache
(:data:`cm_bnb_ros._numba.CACHE_DIR`; ``CM_BNB_NUMBA_CACHE_DIR`` sets it) and the node's
first start loads them instead of compiling them (~20 s on 2 busy cores). The cache is
shared by every copy of the package (the venv's, a colcon install space's), so one run
serves them all. ``scripts/setup.sh`` runs it with the shipped YAML. ROS-free: rclpy is
not imported.

The global search is compiled whenever the files select one, also where this machine's
cores would leave no worker for it (``global_workers`` -1).

Exit status: 0; 2 for a bad parameters file (one line on stderr naming it and why).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from cm_bnb_ros.errors import ConfigError

__all__ = ["main", "parameters_from_yaml", "precompile"]

#: Enough cores for any pool the files ask for: the precompile runs no pool, and the
#: global search's settings must not vanish because this machine has few cores.
_ANY_CORES = 1 << 16


def _sections(doc: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every ``ros__parameters`` mapping of a ROS 2 parameters document, with the node path
    (the keys above it) that it applies to."""
    if not isinstance(doc, Mapping):
        return
    for key, value in doc.items():
        if key == "ros__parameters":
            yield path, value
        else:
            yield from _sections(value, path + tuple(p for p in str(key).split("/") if p))


def parameters_from_yaml(path: Path, node_name: str | None = None) -> dict[str, Any]:
    """The parameters a ROS 2 parameters file gives the node ``node_name`` (default: the
    node's, ``rotation_estimator``): its own ``ros__parameters`` and those of the
    wildcards ``/**`` and ``*``, in file order, later ones winning; only the node's
    parameters (:data:`~cm_bnb_ros.node.params.PARAMETERS`): other keys (``use_sim_time``,
    a misspelt name) change nothing the node compiles, and the node reports them itself.

    Raises:
        ConfigError: the file is missing or unreadable, is not YAML, or gives the node no
            parameters section (the message names the file).
    """
    import yaml

    from cm_bnb_ros.node.params import NODE_NAME, PARAMETERS

    name = node_name or NODE_NAME
    known = {p.name for p in PARAMETERS}
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as e:
        raise ConfigError(f"parameters file {path}: cannot read it ({e.strerror or e})") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"parameters file {path}: not YAML ({' '.join(str(e).split())})") from None
    values: dict[str, Any] = {}
    found = False
    for node_path, section in _sections(doc):
        if not node_path or node_path[-1] not in (name, "**", "*"):
            continue
        if not isinstance(section, Mapping):
            raise ConfigError(f"parameters file {path}: {'/'.join(node_path)}: ros__parameters "
                              f"must be a mapping; got {type(section).__name__}")
        found = True
        values.update({k: v for k, v in section.items() if k in known})
    if not found:
        raise ConfigError(f"parameters file {path}: no ros__parameters for the node {name!r} "
                          "(nor for /**)")
    return values


def precompile(values: Mapping[str, Any]) -> tuple[int, float]:
    """Run the node's warm-ups for parameter ``values`` (name -> value, as
    :func:`~cm_bnb_ros.node.params.config_from_values` takes them) in this process.

    Returns:
        (kernels compiled into the cache, seconds taken).

    Raises:
        ConfigError: a bad parameter (named).
    """
    from cm_bnb_ros._numba import CacheState
    from cm_bnb_ros.node.intake import EventIntake
    from cm_bnb_ros.node.params import config_from_values
    from cm_bnb_ros.pipeline.solving import warm_up

    cfg = config_from_values(values, cores=_ANY_CORES)
    before = CacheState.now()
    t0 = time.perf_counter()
    EventIntake.warm_up()
    for settings in (cfg.solver, cfg.global_search):
        if settings is not None:
            warm_up(settings, cfg.camera)
    took = time.perf_counter() - t0
    return CacheState.now().written_since(before), took


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(prog="python -m cm_bnb_ros.node.precompile",
                                 description="Compile the rotation_estimator node's kernels "
                                             "into numba's cache ahead of its first start.")
    ap.add_argument("--params-file", action="append", type=Path, default=[], metavar="YAML",
                    help="the node's parameters file (repeatable, later ones win; none: the "
                         "node's defaults)")
    ap.add_argument("--quiet", action="store_true", help="print nothing on success")
    args = ap.parse_args(argv)
    values: dict[str, Any] = {}
    try:
        for f in args.params_file:
            values.update(parameters_from_yaml(f))
        n, took = precompile(values)
    except ConfigError as e:
        print(f"precompile: {e}", file=sys.stderr)
        return 2
    if not args.quiet:
        from cm_bnb_ros._numba import CACHE_DIR

        what = ", ".join(str(f) for f in args.params_file) or "the node's defaults"
        print(f"precompile: {n} kernel(s) compiled, the rest loaded, in {took:.1f} s, into "
              f"{CACHE_DIR} (for {what})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
