"""The ROS 2 node ``rotation_estimator``: the rclpy side of the pipeline, kept thin.

It is not the only importer of rclpy: ``cm-bnb replay`` and ``cm-bnb record``
(:mod:`cm_bnb_ros.tools.replay`, :mod:`cm_bnb_ros.tools.record`) import it too, inside
their functions (not at module import); ``core``, ``io``, ``pipeline`` and ``sim`` never
do.

* :mod:`cm_bnb_ros.node.params` -- parameters and the frozen :class:`NodeConfig` (which
  holds the pipeline's ``SolveSettings`` -- the first solve's and the global search's --
  and ``PoolConfig``).
* :mod:`cm_bnb_ros.node.intake` -- event messages in, complete windows out (ROS-free).
* :mod:`cm_bnb_ros.node.schedule` -- when each window is published and what: deadlines,
  window order, certificates (ROS-free).
* :mod:`cm_bnb_ros.node.messages` -- ROS messages in and out (event packets, the
  estimate's ``TwistStamped`` and ``TwistWithCovarianceStamped``, the certificate's
  ``DiagnosticStatus``, the event ``Image``, ``DiagnosticArray``).
* :mod:`cm_bnb_ros.node.outputs` -- the node's publishers.
* :mod:`cm_bnb_ros.node.diagnostics` -- the node's counters and its diagnostics status.
* :mod:`cm_bnb_ros.node.estimator` -- the rclpy node class; it solves windows in the
  ROS-free :class:`~cm_bnb_ros.pipeline.pool.SolverPool`.
* :mod:`cm_bnb_ros.node.rotation_estimator` -- ``main()``, the console script.
"""
