"""The branch-and-bound search: its driver, engines, primal heuristics and checkpoints.

This package's ``__init__`` imports nothing of numba (the settings table reads
:data:`ORDERS` from it).
"""

#: The search orders of :attr:`cm_bnb_ros.core.search.bnb.BnBConfig.order`: ``"best-first"``
#: (the highest bound first, Algorithm 1) and ``"farthest-first"`` (the open box farthest from
#: the incumbent first).
ORDERS = ("best-first", "farthest-first")
