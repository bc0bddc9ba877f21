"""Launch the backhoe_dob graph: plant, trajectory, controller and observer (+ recorder).

    ros2 launch backhoe_dob backhoe_dob.launch.py preset:=tuned record:=true
    ros2 launch backhoe_dob backhoe_dob.launch.py mode:=realtime namespace:=rig2

Arguments (``ros2 launch backhoe_dob backhoe_dob.launch.py --show-args``): ``params_file``
(default: the package's config/backhoe_dob.yaml), ``preset`` (paper-sim, paper-cosim,
tuned, tuned-mismatch, dig-swing-dump, dig-swing-dump-mismatch), ``mode`` (lockstep |
realtime), ``cycle`` (dig | dig-swing-dump: the whole cycle with the payload weighed,
docs/payload.md), ``use_dob`` (true | false), ``actuation`` (ideal | hydraulic: the plant
on valves, docs/hydraulics.md), ``record`` (true | false: also start
recorder_node), ``bag_path`` (the recorder's bag directory; empty = bags/backhoe_<time>),
``namespace``, ``exit_when_done`` (auto | true | false: end the launch when the plant has
run the cycle; auto = true in lockstep), ``composed`` (true | false: the four suite nodes in
one process, one executor: the faster lockstep; in realtime on 2 cores the four processes at
real-time priority keep 1 kHz better, see docs/realtime.md), ``lifecycle`` (autostart |
managed: controller and observer start unconfigured and the launch configures, then
activates them through their lifecycle services, docs/ros2.md "Lifecycle"),
``use_sim_time`` (true | false: rclpy's own parameter, given to every node; the recorder
then logs each message at the latest ``/clock``, as ``ros2 bag record --use-sim-time``; the
loop nodes time everything by the states' stamps either way, docs/ros2.md "Sim time").

``preset``, ``mode``, ``cycle``, ``use_dob``, ``actuation`` and ``lifecycle`` are empty by default, which means: as
``params_file`` has it. Only an argument given on the command line reaches the nodes (in a
block of each node's own name, so it beats every block of ``params_file``), and one that
contradicts the preset in effect (``preset:=dig-swing-dump cycle:=dig``) is refused: the
preset would win in the nodes. ``exit_when_done:=auto`` follows the mode in effect, the
``mode`` argument's or else the file's: true in lockstep; in realtime as the file says. With
``record:=true`` the plant waits for its three readers (controller, observer, recorder;
``wait_for_subscribers`` at least 3), so the bag holds the first state.

Every argument and the whole configuration they make with ``params_file`` are checked
before any node starts (an undeclared ``name:=value`` close to one of the arguments, such as
``use_bod:=false``, is refused; any other is warned about and ignored), by the suite's own
loader (as ``backhoe-dob simulate --params``
reads a file): one line for each bad value, exit code 1, nothing left running. A node that
exits with an error ends the launch (exit code 1, naming it); so does the plant once the
cycle is done, with ``exit_when_done``.
"""
import os
import tempfile

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node
import yaml

GRAPH = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
BOOLS = ('true', 'false')
#: Arguments that set a parameter of the same name, empty = as params_file has it.
PARAMETERS = ('preset', 'mode', 'cycle', 'use_dob', 'actuation', 'lifecycle')
#: Arguments of the launch itself, and the values each may take.
CHOICES = {'record': BOOLS, 'composed': BOOLS, 'exit_when_done': ('auto', *BOOLS),
           'use_sim_time': ('', *BOOLS)}
#: The lifecycle nodes, which lifecycle:=managed brings up (configure, then activate).
MANAGED = ('observer_node', 'controller_node')


def _presets(share):
    folder = os.path.join(share, 'config', 'presets')
    return sorted(f[:-5] for f in os.listdir(folder) if f.endswith('.yaml'))


def _fqn(namespace, name):
    namespace = namespace.strip('/')
    return f'/{namespace}/{name}' if namespace else f'/{name}'


def _arguments_given(context, declared):
    """One line for each ``name:=value`` of the command line this launch does not declare:
    a near miss of one of its own (``use_bod``) is refused, any other (an including launch
    file's own, say) only warned about, as a node warns about a parameter it does not know."""
    import difflib

    from launch.logging import get_logger

    lines = []
    for item in context.argv:
        name = item.partition(':=')[0]
        if name in declared or ':=' not in item:
            continue
        close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
        if close:
            lines.append(f'unknown launch argument {name!r} (did you mean {close[0]!r}?)')
        else:
            get_logger('backhoe_dob.launch').warning(
                f'launch argument {name!r} is not one of backhoe_dob.launch.py\'s '
                f'({", ".join(declared)}): ignored')
    return lines


def _namespace_error(namespace):
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace

    try:
        validate_namespace('/' + namespace.strip('/'))
    except InvalidNamespaceException as exc:
        return [f'namespace {namespace!r}: {str(exc).splitlines()[0].rstrip(":")}']
    return []


def _configuration(arg, lines):
    """What the nodes will run with: the parameters the arguments set (only those given),
    the plant's exit_when_done and the launch's own switches; or a RuntimeError with one
    line for each bad argument or value (`lines`: those found already)."""
    from backhoe_dob.core.config import (ConfigError, load_config, paramfile, preset_path,
                                         read_params_file)

    lines = list(lines) + [f'{name} must be one of {", ".join(allowed)}, got {arg[name]!r}'
                           for name, allowed in CHOICES.items() if arg[name] not in allowed]
    if arg['namespace']:
        lines += _namespace_error(arg['namespace'])
    # typed as a -p value is (use_dob:=True is a bool; use_dob:=maybe is refused below)
    given = {name: paramfile.rcl_scalar(arg[name]) for name in PARAMETERS if arg[name]}
    cfg = None
    try:
        values = read_params_file(arg['params_file'])
        preset = given.get('preset') or values.get('preset')
        if preset:
            of_preset = read_params_file(preset_path(preset))
            lines += [f'{name}:={arg[name]} contradicts preset {preset}, which sets {name} '
                      f'{of_preset[name]!r}: give one or the other'
                      for name in given if name in of_preset and of_preset[name] != given[name]]
        cfg = load_config(arg['params_file'], preset=given.get('preset'), overrides={
            **given, **({'bag_path': arg['bag_path']} if arg['bag_path'] else {})})
    except ConfigError as exc:
        lines += exc.lines()
    if cfg is not None and cfg.values['lifecycle'] == 'managed' and arg['composed'] == 'true':
        lines.append('lifecycle managed: this launch drives one lifecycle node per process; '
                     'the composed process holds four: bring them up with ros2 lifecycle set '
                     '(or backhoe-dob run --composed --managed)')
    if lines:
        raise RuntimeError('\n'.join(lines))
    exit_when_done = {'auto': cfg.mode == 'lockstep' or cfg.exit_when_done,
                      'true': True, 'false': False}[arg['exit_when_done']]
    return given, exit_when_done, cfg


def _overrides_file(blocks):
    """A parameter file of one block per node (what launch_ros writes for a dict), for the
    composed process, whose four nodes each read their own block."""
    with tempfile.NamedTemporaryFile('w', prefix='backhoe_dob_launch_', suffix='.yaml',
                                     delete=False) as f:
        yaml.safe_dump({node: {'ros__parameters': params} for node, params in blocks.items()},
                       f)
        return f.name


def _graph(context, share, declared):
    """The nodes, once every argument is known to be good (raises before any starts)."""
    arg = context.launch_configurations
    given, exit_when_done, cfg = _configuration(arg, _arguments_given(context, declared))
    record, composed = arg['record'] == 'true', arg['composed'] == 'true'
    shared = {k: v for k, v in given.items() if k != 'use_dob'}
    plant = {'exit_when_done': exit_when_done}
    if record:
        # the plant starts once the controller, the observer and the recorder read its
        # states, or the bag would miss the first ones (as backhoe-dob run does it)
        plant['wait_for_subscribers'] = max(cfg.wait_for_subscribers, 3)
    extra = {'plant_node': plant,
             'controller_node': {k: v for k, v in given.items() if k == 'use_dob'},
             'recorder_node': {'bag_path': arg['bag_path']} if arg['bag_path'] else {}}
    # rclpy's own parameter, for every node (not the suite's: the loader never sees it)
    ros_own = {'use_sim_time': arg['use_sim_time'] == 'true'} if arg['use_sim_time'] else {}
    overrides = {name: dict(shared, **extra.get(name, {}), **ros_own)
                 for name in GRAPH + ('recorder_node',)}
    managed = MANAGED if cfg.values['lifecycle'] == 'managed' else ()
    nodes = {}
    for name in GRAPH + (('recorder_node',) if record else ()):
        # launch_ros writes a dict into a block of the node's own name
        nodes[name] = (_lifecycle_node if name in managed else Node)(
            package='backhoe_dob', executable=name, name=name, namespace=arg['namespace'],
            parameters=[arg['params_file']] + ([overrides[name]] if overrides[name] else []),
            output='screen', emulate_tty=True)
    if composed:
        # one process for the four (no name: it would rename every node in it); each node
        # declares its own parameters from the same files; it ends when its plant is done
        for name in GRAPH:
            del nodes[name]
        own = _overrides_file({_fqn(arg['namespace'], name): overrides[name]
                               for name in GRAPH})
        nodes['plant_node'] = Node(
            package='backhoe_dob', executable='composed_node', namespace=arg['namespace'],
            parameters=[arg['params_file'], own], output='screen', emulate_tty=True)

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
    handlers += [h for name in managed for h in _bring_up(nodes[name], name)]
    return handlers + list(nodes.values())


def _lifecycle_node(**kw):
    """launch_ros's LifecycleNode (launch_ros has had it since Dashing; wherever this
    launch file's Node imports, so does it)."""
    from launch_ros.actions import LifecycleNode

    return LifecycleNode(**kw)


def _bring_up(node, name):
    """configure once the process is up, activate once configured; a failed configure ends
    the launch (exit code 1, naming the node; its own log line says why)."""
    from launch.actions import OpaqueFunction
    from launch.event_handlers import OnProcessStart
    from launch.events import matches_action
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState
    from lifecycle_msgs.msg import Transition

    def change(transition):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition))

    def failed(_context):
        raise RuntimeError(f'{name} failed to configure (its log above says why)')

    return [RegisterEventHandler(OnProcessStart(
                target_action=node, on_start=[change(Transition.TRANSITION_CONFIGURE)])),
            RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=node, start_state='configuring', goal_state='inactive',
                entities=[change(Transition.TRANSITION_ACTIVATE)])),
            RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=node, start_state='configuring',
                goal_state='unconfigured', entities=[OpaqueFunction(function=failed)]))]


def generate_launch_description():
    share = get_package_share_directory('backhoe_dob')
    # no choices= here: launch would log a refused value twice; _configuration says it once
    arguments = [
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'backhoe_dob.yaml'),
                              description='ROS parameter file of the suite'),
        DeclareLaunchArgument('preset', default_value='',
                              description='gains preset applied on top of params_file: '
                                          f'{", ".join(_presets(share))}; empty = as '
                                          'params_file has it (none unless it names one)'),
        DeclareLaunchArgument('mode', default_value='',
                              description='timing mode: lockstep or realtime; empty = as '
                                          'params_file has it (lockstep unless it says '
                                          'realtime)'),
        DeclareLaunchArgument('cycle', default_value='',
                              description="dig (the paper's) or dig-swing-dump (4-DOF, payload "
                                          'weighed); empty = as params_file has it'),
        DeclareLaunchArgument('use_dob', default_value='',
                              description='true or false: the controller adds the disturbance '
                                          'estimate; empty = as params_file has it'),
        DeclareLaunchArgument('actuation', default_value='',
                              description='ideal or hydraulic (cylinders, valves, pressures: '
                                          'docs/hydraulics.md); empty = as params_file has it'),
        DeclareLaunchArgument('record', default_value='false',
                              description='true or false: also record the topics with '
                                          'recorder_node'),
        DeclareLaunchArgument('bag_path', default_value='',
                              description="recorder's bag directory; empty = as params_file "
                                          'has it (bags/backhoe_<time> unless it names one)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the whole suite'),
        DeclareLaunchArgument('exit_when_done', default_value='auto',
                              description='auto, true or false: end the launch when the plant '
                                          'has run the cycle (auto: in lockstep; in realtime '
                                          "as params_file's exit_when_done)"),
        DeclareLaunchArgument('lifecycle', default_value='',
                              description='autostart or managed: controller_node and '
                                          'observer_node start unconfigured and this launch '
                                          'configures, then activates them (a failed '
                                          'configure ends it); empty = as params_file has '
                                          'it (autostart unless it says managed)'),
        DeclareLaunchArgument('use_sim_time', default_value='',
                              description='true or false, for every node: the recorder logs '
                                          'at the latest /clock (the loop nodes are timed by '
                                          "the states' stamps either way); empty = as "
                                          'params_file has it (false unless it says true)'),
        DeclareLaunchArgument('composed', default_value='false',
                              description='true or false: plant, trajectory, controller and '
                                          'observer in one process (composed_node)'),
    ]
    declared = [a.name for a in arguments]
    return LaunchDescription(arguments + [OpaqueFunction(function=_graph,
                                                         args=[share, declared])])
