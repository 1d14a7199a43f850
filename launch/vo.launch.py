"""Launch vo_node with a parameters file and remappable topics.

``ros2 launch tcsfm_ros vo.launch.py params_file:=... image:=/camera/image_raw
camera_info:=/camera/camera_info use_sim_time:=true``. Needs the ``launch`` packages of a full
ROS 2 install (they are not in the PyPI wheels); importing this file without them fails with
an ImportError that says so.
"""

import os

try:
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError('vo.launch.py needs ROS 2 launch and launch_ros (a full ROS 2 install); '
                      f'they are not importable here: {error}') from error


def generate_launch_description():
    """Return the launch description of one vo_node."""
    default_params = os.path.join(get_package_share_directory('tcsfm_ros'), 'config',
                                  'vo_node.yaml')
    arguments = [
        DeclareLaunchArgument('params_file', default_value=default_params),
        DeclareLaunchArgument('image', default_value='image'),
        DeclareLaunchArgument('camera_info', default_value='camera_info'),
        DeclareLaunchArgument('use_sim_time', default_value='false'),
    ]
    node = Node(
        package='tcsfm_ros', executable='vo_node', name='vo_node', output='screen',
        parameters=[LaunchConfiguration('params_file'),
                    {'use_sim_time': LaunchConfiguration('use_sim_time')}],
        remappings=[('image', LaunchConfiguration('image')),
                    ('camera_info', LaunchConfiguration('camera_info'))])
    return LaunchDescription(arguments + [node])
