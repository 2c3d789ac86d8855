"""The ROS 2 node ``rotation_estimator`` (the only package that imports rclpy).

* :mod:`cm_bnb_ros.node.params` -- parameters and the frozen :class:`NodeConfig`.
* :mod:`cm_bnb_ros.pipeline.pool` -- the ROS-free solver process pool.
* :mod:`cm_bnb_ros.node.estimator` -- the rclpy node class.
* :mod:`cm_bnb_ros.node.rotation_estimator` -- ``main()``, the console script.
"""
