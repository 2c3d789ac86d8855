"""The coupled bounds' settings and their checks (imports no numba: the front ends'
settings check them before anything is solved).

* :data:`PAIR_TILES` -- the tile sides of the pair-coupled bound
  (:mod:`~cm_bnb_ros.core.bounds.pairs`);
* :func:`check_tile` -- one tile side;
* :func:`check_coupled_bounds` -- :class:`~cm_bnb_ros.core.search.bnb.BnBConfig`'s
  ``taylor_radius``, ``pair_radius`` and ``pair_tile`` (also called by
  :class:`~cm_bnb_ros.pipeline.solving.SolveSettings`).
"""

from __future__ import annotations

from cm_bnb_ros.core.checks import check_nonnegative
from cm_bnb_ros.errors import ConfigError

__all__ = ["PAIR_TILES", "check_tile", "check_coupled_bounds"]

#: Tile sides of the pair-coupled bound, pixels (multiples of its 4 px hash cell).
PAIR_TILES = (4, 8, 16, 32, 64)


def check_tile(tile, name: str = "tile") -> None:
    """Check one tile side (pixels).

    Raises:
        ConfigError: ``tile`` is not one of :data:`PAIR_TILES`; ``key`` is ``name``.
    """
    if isinstance(tile, bool) or tile not in PAIR_TILES:
        raise ConfigError(f"must be one of {PAIR_TILES} pixels; got {tile!r}", key=name)


def check_coupled_bounds(taylor_radius, pair_radius, pair_tile) -> None:
    """Check the coupled bounds' settings: ``taylor_radius`` and ``pair_radius`` (pixels per
    sigma, >= 0, finite; their meaning: :class:`~cm_bnb_ros.core.search.bnb.BnBConfig`) and
    ``pair_tile`` (:func:`check_tile`).

    Raises:
        ConfigError: the first bad value, ``key`` its name.
    """
    check_nonnegative(taylor_radius, "taylor_radius", " (pixels per sigma)")
    check_nonnegative(pair_radius, "pair_radius", " (pixels per sigma)")
    check_tile(pair_tile, "pair_tile")
