"""Launch the rotation_estimator node with config/rotation_estimator.yaml (ROS 2 Jazzy).

    ros2 launch cm_bnb_ros rotation_estimator.launch.py [params_file:=/path/to.yaml]
        [events_topic:=/event_camera/events] [camera_info_topic:=/event_camera/camera_info]

``events_topic`` and ``camera_info_topic`` override the parameters file only when given
(non-empty); left out, the file's values hold (the shipped YAML: ``/event_camera/events``
and no CameraInfo topic, i.e. the intrinsics parameters).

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
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

#: launch arguments that override the parameter of the same name when given
OVERRIDES = ("events_topic", "camera_info_topic")


def _node(context):
    """The node, with the parameters file and only the overrides that were given."""
    given = {}
    for name in OVERRIDES:
        value = LaunchConfiguration(name).perform(context)
        if value:
            given[name] = value
    params = [LaunchConfiguration("params_file").perform(context)]
    if given:
        params.append(given)
    return [Node(
        package="cm_bnb_ros",
        executable="rotation_estimator",
        name="rotation_estimator",
        output="screen",
        emulate_tty=True,
        parameters=params,
        # SIGINT first: the node finishes the windows in flight, then exits 0.
        sigterm_timeout="15",
    )]


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("cm_bnb_ros"), "config",
                                  "rotation_estimator.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="parameters file of the node"),
        DeclareLaunchArgument("events_topic", default_value="",
                              description="event packets (EventPacket or dvs EventArray); "
                                          "empty: the parameters file's events_topic"),
        DeclareLaunchArgument("camera_info_topic", default_value="",
                              description="CameraInfo topic; empty: the parameters file's "
                                          "camera_info_topic (the shipped one: none, the "
                                          "intrinsics parameters)"),
        OpaqueFunction(function=_node),
    ])
