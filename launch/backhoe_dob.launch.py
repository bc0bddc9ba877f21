"""Launch the backhoe_dob graph: plant, trajectory, controller and observer (+ recorder).

    ros2 launch backhoe_dob backhoe_dob.launch.py mode:=realtime preset:=paper-sim record:=true

Arguments: ``params_file`` (default: the package's config/backhoe_dob.yaml), ``preset``
(paper-sim, paper-cosim, tuned, tuned-mismatch; empty = none), ``mode`` (lockstep |
realtime), ``cycle`` (dig | dig-swing-dump: the whole cycle with the payload weighed,
docs/payload.md), ``use_dob`` (true | false), ``record`` (true | false: also start
recorder_node), ``namespace``, ``composed`` (true | false: the four suite nodes in one
process, one executor: the faster lockstep; in realtime on 2 cores the four processes at
real-time priority keep 1 kHz better, see docs/realtime.md).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    share = get_package_share_directory('backhoe_dob')
    default_params = os.path.join(share, 'config', 'backhoe_dob.yaml')
    params_file = LaunchConfiguration('params_file')
    overrides = {
        'mode': LaunchConfiguration('mode'),
        'preset': LaunchConfiguration('preset'),
        'cycle': LaunchConfiguration('cycle'),
    }
    args = [
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS parameter file of the suite'),
        DeclareLaunchArgument('preset', default_value='',
                              description='gains preset applied on top of params_file'),
        DeclareLaunchArgument('mode', default_value='lockstep',
                              description='lockstep or realtime'),
        DeclareLaunchArgument('cycle', default_value='dig',
                              description='dig (the paper\'s) or dig-swing-dump (4-DOF, payload '
                                          'weighed)'),
        DeclareLaunchArgument('use_dob', default_value='true',
                              description='controller adds the disturbance estimate'),
        DeclareLaunchArgument('record', default_value='false',
                              description='also record the topics with recorder_node'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the whole suite'),
        DeclareLaunchArgument('composed', default_value='false',
                              description='plant, trajectory, controller and observer in one '
                              'process (composed_node)'),
    ]
    composed = LaunchConfiguration('composed')
    ns = LaunchConfiguration('namespace')

    def node(executable, extra=None, condition=None):
        params = [params_file, overrides]
        if extra:
            params.append(extra)
        return Node(package='backhoe_dob', executable=executable, name=executable,
                    namespace=ns, parameters=params, output='screen', emulate_tty=True,
                    condition=condition)

    use_dob = {'use_dob': ParameterValue(LaunchConfiguration('use_dob'), value_type=bool)}
    separate = UnlessCondition(composed)
    return LaunchDescription(args + [
        node('plant_node', condition=separate),
        node('trajectory_node', condition=separate),
        node('controller_node', use_dob, condition=separate),
        node('observer_node', condition=separate),
        # one process for the four (no name: it would rename every node in it); each node
        # reads its own block of the same parameter file
        Node(package='backhoe_dob', executable='composed_node', namespace=ns,
             parameters=[params_file, overrides, use_dob], output='screen', emulate_tty=True,
             condition=IfCondition(composed)),
        node('recorder_node', condition=IfCondition(LaunchConfiguration('record'))),
    ])
