"""From events to per-window answers (ROS-free; imports neither rclpy nor the tools).

Modules:

* :mod:`cm_bnb_ros.pipeline.windows` -- cutting an event stream into windows
  (:class:`~cm_bnb_ros.pipeline.windows.WindowCutter`, ``cut_windows``; the cap's one
  subsampling rule); its numba kernel is in ``_cut_kernel``.
* :mod:`cm_bnb_ros.pipeline.jobs` -- :class:`~cm_bnb_ros.pipeline.jobs.WindowJob`, a
  window as a solver job (one constructor, ``WindowJob.from_window``).
* :mod:`cm_bnb_ros.pipeline.solving` -- ``METHODS``, ``SolveSettings`` (every solver
  check), ``solve_problem``, ``solve_job`` (one window to its
  :class:`~cm_bnb_ros.core.result.WindowResult`) and ``warm_up``.
* :mod:`cm_bnb_ros.pipeline.warm_start` -- ``WarmStart``: where a pool's next window
  starts (the line through the latest estimates).
* :mod:`cm_bnb_ros.pipeline.pool` -- THE worker pool (``PoolConfig``, ``SolverPool``,
  ``available_cores``) used by the node and ``cm-bnb estimate``; its worker process is
  in ``_worker``, and the in-order release, drop policy and bookkeeping both backends
  share in ``_ordering`` (``OrderedPool``).
* :mod:`cm_bnb_ros.pipeline.dask_pool` -- the same pool on a Dask distributed cluster
  (``DaskPool``) and ``make_pool``, which picks the backend by ``scheduler_address``; its
  worker-side plugin and task are in ``_dask_worker``.
"""
