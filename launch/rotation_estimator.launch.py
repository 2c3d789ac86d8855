"""Launch the rotation_estimator node with config/rotation_estimator.yaml (ROS 2 Jazzy).

    ros2 launch cm_bnb_ros rotation_estimator.launch.py [params_file:=/path/to.yaml]
        [events_topic:=/event_camera/events] [camera_info_topic:=]

Needs launch / launch_ros: a ROS 2 Jazzy install, or the venv of scripts/setup.sh (which
installs them from the vendored upstream sources). test/node/test_ros2_cli.py launches it
with and without these arguments. On Ctrl-C launch sends SIGINT; the node stops taking
packets at once, finishes or reports its windows in flight within its shutdown_timeout_s
(1 s in the shipped YAML) and exits 0, well before launch's SIGTERM escalation
(sigterm_timeout, 15 s) would end it.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("cm_bnb_ros"), "config",
                                  "rotation_estimator.yaml")
    params_file = LaunchConfiguration("params_file")
    events_topic = LaunchConfiguration("events_topic")
    camera_info_topic = LaunchConfiguration("camera_info_topic")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="parameters file of the node"),
        DeclareLaunchArgument("events_topic", default_value="/event_camera/events",
                              description="event packets (EventPacket or dvs EventArray)"),
        DeclareLaunchArgument("camera_info_topic", default_value="",
                              description="CameraInfo topic; empty: intrinsics parameters"),
        Node(
            package="cm_bnb_ros",
            executable="rotation_estimator",
            name="rotation_estimator",
            output="screen",
            emulate_tty=True,
            parameters=[params_file, {"events_topic": events_topic,
                                      "camera_info_topic": camera_info_topic}],
            # SIGINT first: the node finishes the windows in flight, then exits 0.
            sigterm_timeout="15",
        ),
    ])
