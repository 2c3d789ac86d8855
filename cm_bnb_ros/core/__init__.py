"""The mathematics of the estimator, ROS-free: globally optimal contrast maximisation.

Modules (the layering runs top to bottom; none imports one listed below it):

* :mod:`~cm_bnb_ros.core.result` -- ``Status``, ``SolveResult``, ``WindowResult``: what a
  solve and a window end with (imports nothing of the solver).
* :mod:`~cm_bnb_ros.core.camera` -- ``CameraModel`` (pinhole + plumb_bob), undistortion
  into bearings; pickles without its cached tables.
* :mod:`~cm_bnb_ros.core.problem` -- ``Problem`` (one window as bearings and times) and
  ``subsample_indices``, the one subsampling rule.
* :mod:`~cm_bnb_ros.core.warp` -- the rotational warp (eqs. 8-9) and its sign convention.
* :mod:`~cm_bnb_ros.core.synthetic` -- small synthetic windows with a known rotation.
* :mod:`~cm_bnb_ros.core.images` -- discrete and continuous event images and contrasts.
* :mod:`~cm_bnb_ros.core.geometry` -- the disc of every event over a box of angular
  velocities (eqs. 18-22), pixel ranges and blocks, and what the bounds share.
* :mod:`~cm_bnb_ros.core.bounds_discrete` -- ``DiscreteBounder``: sure/maybe (default),
  disc-max and R-IQP bounds of the discrete contrast, with their proofs.
* :mod:`~cm_bnb_ros.core.bounds_incremental` -- ``IncrementalDiscreteBounder``: the
  sure/maybe bound reusing a box's classification in its sub-boxes (the BnB's fast path).
* :mod:`~cm_bnb_ros.core.bounds_continuous` -- ``ContinuousBounder``: per-event bounds of
  the continuous contrast, mass-coupled (lattice mass, knapsack, self-energy) by default.
* :mod:`~cm_bnb_ros.core.smooth` -- the C1 cut-Gaussian objective and its Newton ascent;
  its kernels are in ``_smooth_kernels`` and ``_smooth_hessian``, the Newton run in
  ``_newton``.
* :mod:`~cm_bnb_ros.core.bounds_taylor` -- ``TaylorBounder``: the second-order bound of
  the continuous contrast over small boxes (exact first-order motion of every event,
  a rigorous per-event remainder; uses the warp Jacobian of ``_smooth_kernels``).
* :mod:`~cm_bnb_ros.core.bound_settings` -- the coupled bounds' settings (tile sides,
  radii) and their checks (imports no numba).
* :mod:`~cm_bnb_ros.core.bounds_pairs` -- ``PairBounder``: the pair-coupled bound of the
  continuous image's sum of squares (pairs of events, a shared 2-D flow per image tile, a
  rigorous remainder), for mid-size boxes; the lattice overlap envelope of two events in
  :mod:`~cm_bnb_ros.core.pair_envelope`, the warp's second derivatives and third-derivative
  bound in ``_warp_hessian``.
* :mod:`~cm_bnb_ros.core.local` -- ``LocalConfig`` and ``solve_local``: the CMGD / CMRW
  local baselines, by the smooth Newton ascent of ``smooth``.
* :mod:`~cm_bnb_ros.core.multistart` -- the BnB's primal heuristics (local ascents, the
  multistart grid).
* :mod:`~cm_bnb_ros.core.bnb` -- ``BnBConfig`` and ``solve_bnb``: branch-and-bound
  (Algorithm 1).
* :mod:`~cm_bnb_ros.core.device` -- ``resolve_device``: "cpu" or "cuda", with what is missing
  when cuda cannot run (imports no numba).
* :mod:`~cm_bnb_ros.core.cuda_bounds` -- the continuous bound for thousands of boxes per
  launch on a GPU and ``solve_bnb_cuda`` (numba-cuda; kernels in ``_cuda_kernels``).

Numba kernels are private (``_name``) behind validated public functions and compile at
their first call (:mod:`cm_bnb_ros._numba`), never at import.
"""
