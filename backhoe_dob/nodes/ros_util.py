"""Helpers every node shares: time stamps, QoS profiles, JointState conversion, throttled
logging and the ``main()`` wrapper.

Symbols: ``n`` joints; arrays are ``NDArray[np.float64]`` of shape ``(n,)`` in SI units
(rad, rad/s, N m), ordered as the ``joint_names`` the caller passes, whatever order the
message uses.
"""
from __future__ import annotations

import array
import ctypes
import faulthandler
import math
import os
import signal
import sys
import threading
import time
from typing import Callable, Iterable, Sequence

from builtin_interfaces.msg import Time
import numpy as np
from numpy.typing import ArrayLike, NDArray
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from backhoe_dob.nodes.params import ros_args_error, use_command_line
from backhoe_dob.topics import (FRONTEND_READ, LOG_DEPTH, RELIABLE, TOPIC_BY_NAME,
                                TRANSIENT_LOCAL)
from backhoe_dob.nodes.runtime import ExecutorKind, spin
from backhoe_dob.nodes.realtime import DEFAULT_TIMER_SLACK_NS

__all__ = [
    'CLOCK_QOS',
    'COMMAND_QOS',
    'ESTIMATE_QOS',
    'JOINT_STATE_FIELDS',
    'JointStateRejected',
    'NS_PER_S',
    'PARENT_ENV',
    'STATE_QOS',
    'TRAJECTORY_QOS',
    'SHUTDOWN_TIMEOUT_S',
    'ShutdownSignals',
    'ThrottledLogger',
    'arrays_to_joint_state',
    'die_with_parent',
    'joint_state_to_arrays',
    'ns_to_stamp',
    'prepare_process',
    'run_node',
    'stamp_to_ns',
]

NS_PER_S = 1_000_000_000

JOINT_STATE_FIELDS = ('position', 'velocity', 'effort')

def topic_qos(name: str, *, writer: bool = False, node: str = '', mode: str = 'lockstep',
              frontend: bool = False, read_as: tuple[str, int] | None = None) -> QoSProfile:
    """The QoS profile of topic `name` (:data:`backhoe_dob.topics.TOPICS`, the one place
    it is written): for a writer (logged topics keep :data:`~backhoe_dob.topics.LOG_DEPTH`
    of `mode`), for a reader in `node` (its own depth where the table gives one), for a
    frontend's reader (best effort, the newest only) or a reader that asks for
    ``read_as`` (reliability, depth) from the table (another robot interface's)."""
    topic = TOPIC_BY_NAME[name]
    if writer:
        reliability, depth = topic.reliability, topic.writer_depth(mode)
    elif read_as is not None:
        reliability, depth = read_as
    elif frontend:
        reliability, depth = FRONTEND_READ
    else:
        reliability, depth = topic.reader(node, mode)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == RELIABLE
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if topic.durability == TRANSIENT_LOCAL
                    else DurabilityPolicy.VOLATILE))


#: Readers' profiles of the loop's topics, from the table (for tests and tools).
STATE_QOS = topic_qos('joint_states')
COMMAND_QOS = topic_qos('effort_command')
TRAJECTORY_QOS = topic_qos('reference_trajectory')
CLOCK_QOS = topic_qos('clock')
#: How frontends read an estimate: best effort, the newest only.
ESTIMATE_QOS = topic_qos('bucket_wrench_estimate', frontend=True)


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(ns: int, stamp: Time | None = None) -> Time:
    """Integer nanoseconds to ``builtin_interfaces/Time``.

    Parameters
    ----------
    ns : int
        Time (ns); negative times keep ``0 <= nanosec < 1e9``.
    stamp : builtin_interfaces.msg.Time, optional
        Message to fill in place (no allocation); a new one if omitted.
    """
    sec, nanosec = divmod(int(ns), NS_PER_S)
    if stamp is None:
        return Time(sec=sec, nanosec=nanosec)
    stamp.sec = sec
    stamp.nanosec = nanosec
    return stamp


class JointStateRejected(ValueError):
    """A JointState the receiver must not use; `reason` says why, in one line."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def joint_state_to_arrays(
    msg: JointState,
    joint_names: Sequence[str],
    fields: Sequence[str] = ('position', 'velocity'),
    last_stamp_ns: int | None = None,
    allow_extra: bool = False,
) -> tuple[NDArray[np.float64], ...]:
    """Read `fields` of a JointState by joint name.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        Received state; the joints may come in any order.
    joint_names : sequence of str, shape (n,)
        Joints wanted, in the order of the returned arrays. A list is fastest.
    fields : sequence of {'position', 'velocity', 'effort'}
        Fields to read; others may be empty or of any length.
    last_stamp_ns : int, optional
        Stamp of the last accepted message (ns); an older ``header.stamp`` is rejected
        (equal is accepted).
    allow_extra : bool
        Accept (and ignore) joints that are not in `joint_names`, as a ros2_control
        ``joint_state_broadcaster`` publishes every joint of the robot.

    Returns
    -------
    tuple of NDArray[np.float64], each shape (n,)
        One new array per field, in `fields` order.

    Raises
    ------
    JointStateRejected
        Duplicated, unknown (unless `allow_extra`) or missing names, a field whose length
        differs from the names,
        a stamp older than `last_stamp_ns`, or a non-finite value.
    """
    names = msg.name
    n = len(names)
    raw = []
    for field in fields:
        if field not in JOINT_STATE_FIELDS:
            raise ValueError(f'unknown JointState field {field!r}')
        values = getattr(msg, field)
        if len(values) != n:
            raise JointStateRejected(f'{field} has {len(values)} values for {n} names')
        # NaN and inf propagate through a sum; a finite sum proves every value finite
        if not math.isfinite(sum(values)):
            bad = [i for i, value in enumerate(values) if not math.isfinite(value)]
            if bad:
                raise JointStateRejected(
                    f'non-finite {field} {values[bad[0]]} for joint {names[bad[0]]!r}')
        raw.append(values)
    if last_stamp_ns is not None:
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if stamp_ns < last_stamp_ns:
            raise JointStateRejected(
                f'stamp {stamp_ns * 1e-9:.9f} s is older than the last one '
                f'({last_stamp_ns * 1e-9:.9f} s)')
    if names == joint_names or (not isinstance(joint_names, list) and names == list(joint_names)):
        return tuple(np.array(values, dtype=np.float64) for values in raw)
    perm = _permutation(names, joint_names, allow_extra)
    return tuple(np.asarray(values, dtype=np.float64)[perm] for values in raw)


_PERMUTATIONS: dict[tuple[tuple[str, ...], tuple[str, ...], bool], NDArray[np.intp]] = {}


def _permutation(names: Sequence[str], joint_names: Sequence[str],
                 allow_extra: bool = False) -> NDArray[np.intp]:
    """Indices into `names` of each of `joint_names`; cached, as senders rarely reorder."""
    key = (tuple(names), tuple(joint_names), allow_extra)
    perm = _PERMUTATIONS.get(key)
    if perm is not None:
        return perm
    index = {name: i for i, name in enumerate(names)}
    if len(index) != len(names):
        seen = set()
        for name in names:
            if name in seen:
                raise JointStateRejected(f'duplicated joint name {name!r}')
            seen.add(name)
    try:
        perm = np.array([index[name] for name in joint_names], dtype=np.intp)
    except KeyError as exc:
        raise JointStateRejected(f'missing joint {exc.args[0]!r}') from None
    if len(names) != len(joint_names) and not allow_extra:
        unknown = sorted(set(names) - set(joint_names))
        raise JointStateRejected(f'unknown joint {unknown[0]!r}')
    if len(_PERMUTATIONS) >= 64:
        _PERMUTATIONS.clear()
    _PERMUTATIONS[key] = perm
    return perm


def arrays_to_joint_state(
    joint_names: Sequence[str],
    stamp_ns: int,
    *,
    position: ArrayLike | None = None,
    velocity: ArrayLike | None = None,
    effort: ArrayLike | None = None,
    frame_id: str = '',
    msg: JointState | None = None,
) -> JointState:
    """Fill a JointState from arrays ordered as `joint_names`.

    Parameters
    ----------
    joint_names : sequence of str, shape (n,)
        Joint names, written to ``msg.name``.
    stamp_ns : int
        ``header.stamp`` (ns).
    position, velocity, effort : array_like, shape (n,), optional
        Values (rad, rad/s, N m); an omitted field is sent empty.
    frame_id : str
        ``header.frame_id``.
    msg : sensor_msgs.msg.JointState, optional
        Message to reuse: fields of the right length are overwritten in place, so a node
        publishing at 1 kHz allocates nothing. rclpy serialises on ``publish``, so reuse
        right after publishing is safe.

    Returns
    -------
    sensor_msgs.msg.JointState
        `msg`, or a new message.

    Raises
    ------
    ValueError
        A field whose length is not ``len(joint_names)``.
    """
    n = len(joint_names)
    if msg is None:
        msg = JointState()
        msg.name = list(joint_names)
    elif msg.name != joint_names:
        msg.name = list(joint_names)
    ns_to_stamp(stamp_ns, msg.header.stamp)
    if msg.header.frame_id != frame_id:
        msg.header.frame_id = frame_id
    for field, values in (('position', position), ('velocity', velocity), ('effort', effort)):
        current = getattr(msg, field)
        if values is None:
            if len(current):
                setattr(msg, field, array.array('d'))
            continue
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (n,):
            raise ValueError(f'{field} has shape {values.shape}, expected ({n},)')
        if len(current) == n:
            np.frombuffer(current, dtype=np.float64)[:] = values
        else:
            setattr(msg, field, array.array('d', values.tobytes()))
    return msg


class ThrottledLogger:
    """Log each kind of message at most once per period, counting what it held back.

    The text is formatted only when it is emitted, so a suppressed call in a 1 kHz callback
    costs a dictionary look-up.

    Parameters
    ----------
    logger : rclpy logger
        Usually ``node.get_logger()``.
    period_sec : float
        Shortest time between two messages of one key (s).
    clock : callable
        Monotonic time source (s).

    Examples
    --------
    >>> throttled = ThrottledLogger(node.get_logger(), 1.0)
    >>> throttled.warning('bad_state', 'rejected joint_states: %s', exc.reason)
    """

    def __init__(self, logger, period_sec: float = 1.0, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._logger = logger
        self._period = float(period_sec)
        self._clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def _emit(self, level: str, key: str, fmt: str, args: Iterable) -> bool:
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        self._last[key] = now
        text = fmt % tuple(args) if args else fmt
        held = self._suppressed.pop(key, 0)
        if held:
            text += f' ({held} more like this in the last {now - last:.1f} s)'
        # rclpy keys its logging call sites by source line and refuses a second severity at
        # one site ("Logger severity cannot be changed between calls"): one line per level.
        if level == 'debug':
            self._logger.debug(text)
        elif level == 'info':
            self._logger.info(text)
        elif level == 'warning':
            self._logger.warning(text)
        else:
            self._logger.error(text)
        return True

    def debug(self, key: str, fmt: str, *args) -> bool:
        """Log at DEBUG unless `key` was logged within the period; ``True`` if emitted."""
        return self._emit('debug', key, fmt, args)

    def info(self, key: str, fmt: str, *args) -> bool:
        """Log at INFO unless `key` was logged within the period; ``True`` if emitted."""
        return self._emit('info', key, fmt, args)

    def warning(self, key: str, fmt: str, *args) -> bool:
        """Log at WARN unless `key` was logged within the period; ``True`` if emitted."""
        return self._emit('warning', key, fmt, args)

    def error(self, key: str, fmt: str, *args) -> bool:
        """Log at ERROR unless `key` was logged within the period; ``True`` if emitted."""
        return self._emit('error', key, fmt, args)

    def suppressed(self, key: str) -> int:
        """Messages of `key` held back since it was last emitted."""
        return self._suppressed.get(key, 0)


SHUTDOWN_TIMEOUT_S = 8.0
"""Longest clean shutdown after the first SIGINT/SIGTERM before the process exits anyway (s).

Below launch's own escalation (SIGTERM after 5 s, SIGKILL after 10 s), which it would
otherwise end with a SIGKILL that loses the recorder's summary."""


class ShutdownSignals:
    """SIGINT and SIGTERM start one clean shutdown; later ones are ignored.

    A terminal's Ctrl-C under ``ros2 launch`` reaches every node twice: from the terminal
    (to the whole process group) and from launch, which forwards it. Python's default
    SIGINT handler raises ``KeyboardInterrupt`` wherever the second one lands, in
    ``destroy_node`` or while the recorder writes its summary, so the node died with a
    traceback and exit -2 and the bag lost its index. Installed before ``rclpy.init``,
    this handler is the one rclpy's own handler chains to: rclpy shuts the context down
    (which ends the spin), and this one only notes the signal, never raises. If the
    shutdown has not finished `timeout` seconds after the first signal, the process exits
    at once with status 1 and one line on stderr (2 s later, if even that cannot run, with
    every thread's stack from `faulthandler`).

    Parameters
    ----------
    timeout : float
        Hard limit of the clean shutdown (s).
    name : str
        Label of the stderr line.
    """

    def __init__(self, timeout: float = SHUTDOWN_TIMEOUT_S, name: str = 'node') -> None:
        self.timeout = float(timeout)
        self.name = name
        self.received: list[int] = []
        self._timer: threading.Timer | None = None
        self._previous: dict[int, object] = {}

    @property
    def requested(self) -> bool:
        """A signal has arrived: the process is shutting down."""
        return bool(self.received)

    def install(self) -> ShutdownSignals:
        """Take over SIGINT and SIGTERM (main thread only; before ``rclpy.init``), and the
        signals `backhoe_dob.nodes.entry` noted while the node's module was imported."""
        from . import entry

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        early, entry.RECEIVED[:] = list(entry.RECEIVED), []
        for sig in early:
            self._handle(sig, None)
        return self

    def restore(self) -> None:
        """Give SIGINT and SIGTERM back to the handlers found by `install`."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame) -> None:
        self.received.append(signum)
        if len(self.received) > 1:
            return  # the shutdown the first one started is under way
        self._timer = threading.Timer(self.timeout, self._expire)
        self._timer.daemon = True
        self._timer.start()
        # backstop for a main thread stuck in C code with the GIL held, where no Python
        # thread runs: faulthandler's own C thread dumps every thread's stack (to find the
        # hang) and exits with status 1
        faulthandler.dump_traceback_later(self.timeout + 2.0, exit=True)

    def _expire(self) -> None:
        print(f'{self.name}: clean shutdown took longer than {self.timeout:g} s; exiting',
              file=sys.stderr, flush=True)
        os._exit(1)

    def done(self) -> None:
        """The clean shutdown finished: stop the timer and ignore SIGINT and SIGTERM.

        The process is about to exit; Python's finalization would put the default
        handlers back, and a late second signal would then kill it with status -2.
        """
        if self._timer is not None:
            self._timer.cancel()
            faulthandler.cancel_dump_traceback_later()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


PARENT_ENV = 'BACKHOE_PARENT_PID'
"""Environment variable naming the process a node must not outlive (``backhoe-dob run``)."""

_PR_SET_PDEATHSIG = 1


def die_with_parent(env: dict[str, str] | None = None) -> bool:
    """Ask the kernel for a SIGTERM when the process named by `PARENT_ENV` dies.

    ``backhoe-dob run`` sets it for its nodes, so killing ``run`` by any means (SIGKILL
    included) ends them cleanly. If the parent is already gone, SIGTERM comes at once.
    Linux only; elsewhere and without the variable it does nothing.

    Returns
    -------
    bool
        Whether the request was made.
    """
    value = (os.environ if env is None else env).get(PARENT_ENV, '')
    if not value.isdigit() or not sys.platform.startswith('linux'):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        return False
    if os.getppid() != int(value):  # it died before we asked
        os.kill(os.getpid(), signal.SIGTERM)
    return True


#: Environment variables Fast DDS reads its XML profiles from (either name).
PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def use_suite_dds_profile(env: dict | None = None) -> str | None:
    """Point Fast DDS at the suite's profile unless the user chose a profile or another RMW.

    ``config/fastdds_local.xml``: 0.25 s participant announcements, 100 ms writer
    heartbeats, UDP only (Fast DDS's shared-memory transport stopped a publisher for up to
    1 s when a peer restarted; the file says how that was measured).  With
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps would add its shared-memory
    transport to any profile's, so the range becomes ``SYSTEM_DEFAULT`` (rmw leaves the
    transports to the profile) and the profile ``config/fastdds_loopback.xml``, which does
    what rmw's LOCALHOST does on UDP alone (127.0.0.1 only, no multicast); not with
    ``ROS_STATIC_PEERS`` or ``ROS_LOCALHOST_ONLY``, which that file cannot express.  Call
    before ``rclpy.init``; ``env`` defaults to ``os.environ`` (child processes inherit the
    choice).

    Returns the profile now in force (``None``: not Fast DDS).
    """
    from backhoe_dob.core.config import config_dir

    env = os.environ if env is None else env
    rmw = env.get('RMW_IMPLEMENTATION', '')
    if rmw and rmw != 'rmw_fastrtps_cpp':
        return None
    for var in PROFILE_VARS:
        if env.get(var):
            return env[var]
    loopback = (env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
                and not env.get('ROS_STATIC_PEERS') and env.get('ROS_LOCALHOST_ONLY') != '1')
    profile = config_dir() / ('fastdds_loopback.xml' if loopback else 'fastdds_local.xml')
    if not profile.is_file():
        return None
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    if loopback:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    return str(profile)


def prepare_process(name: str, timeout: float = SHUTDOWN_TIMEOUT_S) -> ShutdownSignals:
    """What every node process does before ``rclpy.init``: `ShutdownSignals`,
    `die_with_parent` and `use_suite_dds_profile`. Returns the installed `ShutdownSignals`."""
    use_suite_dds_profile()
    signals = ShutdownSignals(timeout, name=name).install()
    die_with_parent()
    return signals


def run_node(
    node_cls: Callable[..., rclpy.node.Node],
    args: list[str] | None = None,
    *,
    config_errors: tuple[type[BaseException], ...] = (),
    executor: ExecutorKind = 'lean',
    timer_slack_ns: int | None = DEFAULT_TIMER_SLACK_NS,
    node_kwargs: dict | None = None,
    shutdown_timeout: float = SHUTDOWN_TIMEOUT_S,
) -> None:
    """Body of every node's ``main()``: init, construct, spin, clean up.

    ``rclpy.init(args=args)``; construct ``node_cls(**node_kwargs)``; spin it (see
    `backhoe_dob.nodes.runtime.spin`) until SIGINT, SIGTERM or ``rclpy.shutdown``; then
    ``destroy_node()`` and ``rclpy.try_shutdown()``. The first SIGINT or SIGTERM starts a
    clean shutdown that later ones do not interrupt (`ShutdownSignals`); it ends quietly
    with exit status 0.

    Parameters
    ----------
    node_cls : callable
        Node class (or factory).
    args : list of str, optional
        Command line for ``rclpy.init`` (``None``: ``sys.argv``).
    config_errors : tuple of exception classes
        Errors that mean "bad configuration" (e.g. ``(ConfigError,)``). One raised by the
        constructor is printed as one line on stderr, without traceback, and the process
        exits with status 2.
    executor : {'lean', 'single', 'events'}
        Executor kind; the environment variable ``BACKHOE_EXECUTOR`` (``lean``, ``single``
        or ``events``) overrides it, so a benchmark can compare them on unchanged nodes.
    timer_slack_ns : int or None
        Timer slack for the spinning thread.
    node_kwargs : dict, optional
        Keyword arguments for `node_cls`.
    shutdown_timeout : float
        Hard limit of the clean shutdown after the first signal (s).

    Raises
    ------
    SystemExit
        With status 2 on a configuration error or ``--ros-args`` rcl would refuse (one
        line, no traceback).

    Examples
    --------
    >>> def main(args=None):
    ...     run_node(ControllerNode, args, config_errors=(ConfigError,))
    """
    kind = os.environ.get('BACKHOE_EXECUTOR', '').strip() or executor
    if kind not in ('lean', 'single', 'events'):
        print(f'BACKHOE_EXECUTOR must be lean, single or events, got {kind!r}',
              file=sys.stderr, flush=True)
        raise SystemExit(2)
    name = getattr(node_cls, '__name__', 'node')
    bad = ros_args_error(sys.argv if args is None else args)
    if bad:  # rclpy.init would raise with a traceback (nodes' mains say it earlier)
        print(f'{name}: bad --ros-args: {bad}', file=sys.stderr, flush=True)
        raise SystemExit(2)
    signals = prepare_process(name, shutdown_timeout)
    use_command_line(args)
    rclpy.init(args=args)
    node = None
    error = None
    try:
        if signals.requested:  # before rclpy's handler was there to shut the context down
            raise ExternalShutdownException()
        try:
            node = node_cls(**(node_kwargs or {}))
        except config_errors as exc:
            error = exc
        except Exception:
            if not signals.requested:
                raise
            # interrupted while starting: the shut-down context refused an entity
        else:
            try:
                spin(node, executor=kind, timer_slack_ns=timer_slack_ns)
            except Exception:
                if node.context.ok():
                    raise
                # a signal between the constructor and the spin: rcl refused to make the
                # executor's entities on the shut-down context; that is the shutdown
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        signals.done()
    if error is not None:
        lines = error.lines() if hasattr(error, 'lines') else \
            [' '.join(str(error).split()) or type(error).__name__]
        for line in lines:
            print(f'{name}: configuration error: {line}', file=sys.stderr, flush=True)
        raise SystemExit(2)


def log_depth(mode: str) -> int:
    """History depth of the publishers of logged topics in ``mode`` (lockstep/realtime)."""
    return LOG_DEPTH[mode]


def publisher_qos(profile: QoSProfile, depth: int = LOG_DEPTH['realtime']) -> QoSProfile:
    """`profile` with a deep history, as the publishers of logged topics have it
    (:data:`backhoe_dob.topics.LOG_DEPTH` says why); for tests and tools that stand in for
    a node's writer."""
    return QoSProfile(history=profile.history, depth=depth, reliability=profile.reliability,
                      durability=profile.durability)
