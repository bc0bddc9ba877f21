"""Launch the backhoe_dob graph: plant, trajectory, controller and observer (+ recorder).

    ros2 launch backhoe_dob backhoe_dob.launch.py preset:=tuned record:=true
    ros2 launch backhoe_dob backhoe_dob.launch.py mode:=realtime namespace:=rig2

Arguments (``ros2 launch backhoe_dob backhoe_dob.launch.py --show-args``): ``params_file``
(default: the package's config/backhoe_dob.yaml), ``preset`` (paper-sim, paper-cosim,
tuned, tuned-mismatch, dig-swing-dump, dig-swing-dump-mismatch; empty = none), ``mode``
(lockstep | realtime), ``cycle`` (dig | dig-swing-dump: the whole cycle with the payload
weighed, docs/payload.md), ``use_dob`` (true |
false), ``record`` (true | false: also start recorder_node), ``bag_path`` (the recorder's
bag directory; empty = bags/backhoe_<time>), ``namespace``, ``exit_when_done`` (auto | true
| false: end the launch when the plant has run the dig cycle; auto = true in lockstep),
``composed`` (true | false: the four suite nodes in one process, one executor: the faster
lockstep; in realtime on 2 cores the four processes at real-time priority keep 1 kHz
better, see docs/realtime.md).

Every argument is checked before any node starts, so a bad one leaves nothing running. A
node that exits with an error ends the launch (exit code 1, naming it); so does the plant
once the cycle is done, with ``exit_when_done``.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node

GRAPH = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
BOOLS = ('true', 'false')


def _presets(share):
    folder = os.path.join(share, 'config', 'presets')
    return sorted(f[:-5] for f in os.listdir(folder) if f.endswith('.yaml'))


def _graph(context, share):
    """The nodes, once every argument is known to be good (raises before any starts)."""
    arg = context.launch_configurations
    params_file = arg['params_file']
    if not os.path.isfile(params_file):
        raise RuntimeError(f'params_file not found: {params_file}')
    from backhoe_dob.core.config import paramfile
    from backhoe_dob.core.errors import ConfigError
    try:
        paramfile.load(params_file)
    except ConfigError as exc:
        raise RuntimeError(str(exc)) from None
    mode, record, composed = arg['mode'], arg['record'] == 'true', arg['composed'] == 'true'
    exit_when_done = {'auto': mode == 'lockstep', 'true': True, 'false': False}[
        arg['exit_when_done']]
    shared = {'mode': mode, 'preset': arg['preset'], 'cycle': arg['cycle']}
    extra = {'plant_node': {'exit_when_done': exit_when_done},
             'controller_node': {'use_dob': arg['use_dob'] == 'true'},
             'recorder_node': {'bag_path': arg['bag_path']} if arg['bag_path'] else {}}
    nodes = {}
    for name in GRAPH + (('recorder_node',) if record else ()):
        nodes[name] = Node(package='backhoe_dob', executable=name, name=name,
                           namespace=arg['namespace'],
                           parameters=[params_file, dict(shared, **extra.get(name, {}))],
                           output='screen', emulate_tty=True)
    if composed:
        # one process for the four (no name: it would rename every node in it); each node
        # declares its own parameters from the same file; it ends when its plant is done
        for name in GRAPH:
            del nodes[name]
        nodes['plant_node'] = Node(
            package='backhoe_dob', executable='composed_node', namespace=arg['namespace'],
            parameters=[params_file, dict(shared, **extra['plant_node'],
                                          **extra['controller_node'])],
            output='screen', emulate_tty=True)

    names = {id(node): name for name, node in nodes.items()}

    def on_exit(event, _context):
        if event.returncode != 0:
            # raised in launch: one error line, the others stopped, exit code 1
            name = names.get(id(event.action), event.action.name)
            name = 'composed_node' if composed and name == 'plant_node' else name
            raise RuntimeError(f'{name} exited with code {event.returncode}')
        if exit_when_done and event.action is nodes['plant_node']:
            return [EmitEvent(event=Shutdown(reason='the dig cycle is done'))]
        return None

    handlers = [RegisterEventHandler(OnProcessExit(target_action=node, on_exit=on_exit))
                for node in nodes.values()]
    return handlers + list(nodes.values())


def generate_launch_description():
    share = get_package_share_directory('backhoe_dob')
    return LaunchDescription([
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'backhoe_dob.yaml'),
                              description='ROS parameter file of the suite'),
        DeclareLaunchArgument('preset', default_value='', choices=[''] + _presets(share),
                              description='gains preset applied on top of params_file'),
        DeclareLaunchArgument('mode', default_value='lockstep',
                              choices=['lockstep', 'realtime'], description='timing mode'),
        DeclareLaunchArgument('cycle', default_value='dig', choices=['dig', 'dig-swing-dump'],
                              description="dig (the paper's) or dig-swing-dump (4-DOF, payload "
                                          'weighed)'),
        DeclareLaunchArgument('use_dob', default_value='true', choices=list(BOOLS),
                              description='controller adds the disturbance estimate'),
        DeclareLaunchArgument('record', default_value='false', choices=list(BOOLS),
                              description='also record the topics with recorder_node'),
        DeclareLaunchArgument('bag_path', default_value='',
                              description="recorder's bag directory; empty = "
                                          'bags/backhoe_<time>'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the whole suite'),
        DeclareLaunchArgument('exit_when_done', default_value='auto',
                              choices=['auto', 'true', 'false'],
                              description='end the launch when the plant has run the cycle '
                                          '(auto: in lockstep)'),
        DeclareLaunchArgument('composed', default_value='false', choices=list(BOOLS),
                              description='plant, trajectory, controller and observer in one '
                                          'process (composed_node)'),
        OpaqueFunction(function=_graph, args=[share]),
    ])
