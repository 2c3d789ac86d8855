"""The mathematics of the estimator, ROS-free: globally optimal contrast maximisation.

The rooms follow the method (none imports a room listed below it, except that a bound
may use the objective's kernels):

* :mod:`~cm_bnb_ros.core.result` -- ``Status``, ``Tolerance`` (the one certificate rule),
  ``SolveResult``, ``WindowResult``: what a solve and a window end with.
* :mod:`~cm_bnb_ros.core.checks` -- the value checks every config shares (numba-free).
* :mod:`~cm_bnb_ros.core.model` -- the camera (``camera``), the rotational warp
  (``warp``, eqs. 8-9), one window as bearings and times (``problem``), the discrete and
  continuous event images and contrasts (``images``), synthetic windows (``synthetic``).
* :mod:`~cm_bnb_ros.core.objective` -- the C1 cut-Gaussian contrast, its derivatives and
  its Newton ascent (``smooth``; kernels in ``_smooth_kernels``, ``_smooth_hessian``,
  ``_newton``).
* :mod:`~cm_bnb_ros.core.bounds` -- upper bounds of the contrast over a box of angular
  velocities, each with its proof: the disc geometry they share (``geometry``, eqs.
  18-22), the discrete sure/maybe bound and its incremental form (``discrete``), the continuous
  mass-coupled bound (``continuous``), the second-order bound (``taylor``), the
  pair-coupled bound (``pairs``, ``pair_envelope``, ``_warp_hessian``), their settings
  (``settings``), and the device twin of the continuous bound (``cuda``, ``device``).
* :mod:`~cm_bnb_ros.core.search` -- branch-and-bound (``bnb``, Algorithm 1: one driver
  for every device), the engine interface it drives and the CPU engines (``engine``; the
  CUDA engine is ``bounds.cuda``'s), and its primal heuristics (``multistart``).
* :mod:`~cm_bnb_ros.core.local` -- ``LocalConfig`` and ``solve_local``: the CMGD / CMRW
  local baselines, by the smooth Newton ascent.

Numba kernels are private (``_name``) behind validated public functions and compile at
their first call (:mod:`cm_bnb_ros._numba`), never at import.
"""
