<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cm_bnb_ros</name>
  <version>0.1.0</version>
  <description>
    Event-camera angular velocity by globally optimal contrast maximisation
    (branch-and-bound; Liu, Parra and Chin, CVPR 2020), with a ROS 2 node.
  </description>
  <maintainer email="cm_bnb_ros@example.com">cm_bnb_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every runtime import of the package and its launch file, as its rosdep key
       (test/test_packaging.py checks the list against the imports). The Python libraries
       with no rosdep key for Jazzy (mcap, distributed, lz4, zstandard) are setup.py's
       install_requires only; dvs_msgs (input_type dvs) is not released for Jazzy. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>event_camera_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
