"""Event-camera simulation with known angular velocity (ROS-free).

* :mod:`cm_bnb_ros.sim.simulator` -- :func:`~cm_bnb_ros.sim.simulator.simulate`,
  :class:`~cm_bnb_ros.sim.simulator.SimConfig`: a camera rotating in a textured sphere,
  contrast-threshold events, ground truth and a simulated IMU (numba kernels in
  ``_render_kernels``).
* :mod:`cm_bnb_ros.sim.motion` -- angular velocity profiles and orientation integration.
* :mod:`cm_bnb_ros.sim.scene` -- equirectangular photo scenes (``dense``, ``sparse``).
* :mod:`cm_bnb_ros.sim.writer` -- :func:`~cm_bnb_ros.sim.writer.write_bag`: a rosbag2 MCAP
  of a simulation (evt3 EventPacket and/or dvs_msgs, IMU, ground truth, CameraInfo).

Import the submodules directly (kept light on purpose: nothing heavy is imported here).
"""
