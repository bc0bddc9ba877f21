"""Entry points of the node executables: SIGINT and SIGTERM are taken before any import.

A node's module imports rclpy, numpy and Pinocchio at the top, which takes seconds on a
loaded machine; a Ctrl-C (or launch's or ``backhoe-dob run``'s SIGINT) in that time raised
KeyboardInterrupt in the middle of an import: a traceback. The executables start here
instead (``setup.py``; ``python -m backhoe_dob.nodes.entry backhoe_dob.nodes.<module>
[args]`` without an install, which ``backhoe-dob run`` uses): this module imports nothing heavy, notes any signal while the node's module is
imported, and `backhoe_dob.nodes.ros_util.ShutdownSignals` takes them over, so the node
then ends at once and quietly, as for a signal at any later moment.
"""
from __future__ import annotations

import importlib
import os
import signal
import sys

#: The executables and the module whose ``main`` each runs.
MODULES = {
    'plant_node': 'plant_node',
    'trajectory_node': 'trajectory_node',
    'controller_node': 'controller_node',
    'observer_node': 'observer_node',
    'recorder_node': 'recorder_node',
    'replay_node': 'replay_node',
    'haptic_bridge_node': 'haptic_bridge_node',
    'frontend_node': 'frontend_node',
    'composed_node': 'composed',
}

#: Signals that arrived before `ShutdownSignals` was installed.
RECEIVED: list[int] = []

#: In a node's environment (``backhoe-dob run`` sets it for a node it restarts): start up in
#: SCHED_IDLE, so the import and the model build of a replacement take only what the running
#: loop nodes leave of the CPU, and go back to normal scheduling when the node spins
#: (`backhoe_dob.nodes.realtime.leave_start_idle`).  Only where normal scheduling may be
#: taken back (root, or an RLIMIT_NICE that allows the nice value), else ignored.
START_IDLE_ENV = 'BACKHOE_START_IDLE'
#: Whether this process started in SCHED_IDLE.
STARTED_IDLE = False


def may_leave_idle() -> bool:
    """Whether this process could switch from SCHED_IDLE back to SCHED_OTHER (Linux allows
    it with CAP_SYS_NICE, taken here as root, or an RLIMIT_NICE of at least 20 - nice)."""
    import resource
    try:
        soft = resource.getrlimit(resource.RLIMIT_NICE)[0]
        return os.geteuid() == 0 or soft == resource.RLIM_INFINITY or \
            soft >= 20 - os.nice(0)
    except (OSError, AttributeError, ValueError):
        return False


def start_idle() -> bool:
    """SCHED_IDLE for this process's start-up, if :data:`START_IDLE_ENV` asks and it may be
    left again; True when it was entered (threads started later inherit it)."""
    global STARTED_IDLE
    if os.environ.get(START_IDLE_ENV) != '1' or not may_leave_idle():
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (OSError, AttributeError):
        return False
    STARTED_IDLE = True
    return True


def _note(signum, frame) -> None:
    RECEIVED.append(signum)


def run(executable: str, args: list[str] | None = None):
    """Take the signals, import the node's module and run its ``main``."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _note)
    start_idle()
    module = importlib.import_module(f'backhoe_dob.nodes.{MODULES[executable]}')
    return module.main(args)


def _entry(executable: str):
    def main(args: list[str] | None = None):
        return run(executable, args)
    main.__name__ = main.__qualname__ = executable
    main.__doc__ = f'The {executable} executable.'
    return main


plant_node = _entry('plant_node')
trajectory_node = _entry('trajectory_node')
controller_node = _entry('controller_node')
observer_node = _entry('observer_node')
recorder_node = _entry('recorder_node')
replay_node = _entry('replay_node')
haptic_bridge_node = _entry('haptic_bridge_node')
frontend_node = _entry('frontend_node')
composed_node = _entry('composed_node')


def executable_of(name: str) -> str | None:
    """The executable a command-line name means: ``controller_node`` or the module
    ``backhoe_dob.nodes.controller_node`` (``backhoe_dob.nodes.composed``: composed_node)."""
    if name in MODULES:
        return name
    module = name.removeprefix('backhoe_dob.nodes.')
    return next((exe for exe, mod in MODULES.items() if mod == module), None)


if __name__ == '__main__':
    name = executable_of(sys.argv[1]) if len(sys.argv) > 1 else None
    if name is None:
        print(f'usage: python -m backhoe_dob.nodes.entry {{{",".join(MODULES)}}} [args]',
              file=sys.stderr)
        raise SystemExit(2)
    sys.argv.pop(1)
    sys.argv[0] = name
    # run as __main__, this file is not the module ros_util reads RECEIVED from
    from backhoe_dob.nodes import entry as _entry_module

    _entry_module.run(name)
