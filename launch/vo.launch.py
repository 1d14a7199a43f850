"""Launch vo_node with remappable topics and, optionally, a parameters file.

``ros2 launch tcsfm_ros vo.launch.py params_file:=my_robot.yaml image:=/camera/image_raw
camera_info:=/camera/camera_info use_sim_time:=true``. No parameters file is passed unless
``params_file`` names one: the node's defaults then come from the loaded model's run config (a
file overrides them, so start from ``config/vo_node.yaml``, which lists only the robot's
settings). Needs the ``launch`` packages of a full ROS 2 install (they are not in the PyPI
wheels); importing this file without them fails with an ImportError that says so.
"""

try:
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError('vo.launch.py needs ROS 2 launch and launch_ros (a full ROS 2 install); '
                      f'they are not importable here: {error}') from error


def node_parameters(params_file, use_sim_time):
    """Return the node's ``parameters`` list: the file only when one is given."""
    parameters = [params_file] if params_file else []
    return parameters + [{'use_sim_time': use_sim_time}]


def _node(context):
    params_file = LaunchConfiguration('params_file').perform(context)
    use_sim_time = LaunchConfiguration('use_sim_time').perform(context).lower() == 'true'
    return [Node(
        package='tcsfm_ros', executable='vo_node', name='vo_node', output='screen',
        parameters=node_parameters(params_file, use_sim_time),
        remappings=[('image', LaunchConfiguration('image')),
                    ('camera_info', LaunchConfiguration('camera_info'))])]


def generate_launch_description():
    """Return the launch description of one vo_node."""
    arguments = [
        DeclareLaunchArgument('params_file', default_value='',
                              description='parameters file; empty: none (the model decides)'),
        DeclareLaunchArgument('image', default_value='image'),
        DeclareLaunchArgument('camera_info', default_value='camera_info'),
        DeclareLaunchArgument('use_sim_time', default_value='false'),
    ]
    return LaunchDescription(arguments + [OpaqueFunction(function=_node)])
