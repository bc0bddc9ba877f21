"""The local pool's fork server, started as soon as a command knows it will need one.

The local engine's workers fork from a server that has imported the simulator
(:data:`PRELOAD`, ~0.5 s of imports here).  ``backhoe-dob sweep`` and ``tune`` start it
first thing (:func:`prestart`, from ``cli.main``), so those imports run on the other core
while this process builds its parser (~1.1 s: every subcommand's imports) and reads and
expands the spec, instead of after (docs/sweeps.md, "Small sweeps").  Importing this
module costs nothing (:mod:`multiprocessing` loads only when a server is wanted, ~70 ms),
so every command's ``cli.main`` can ask.
"""
from __future__ import annotations

#: what the server imports before it forks a worker
PRELOAD = ('backhoe_dob.sweep.worker', 'backhoe_dob.core.sim.simulator')

#: the commands whose local engine forks from the server
COMMANDS = ('sweep', 'tune')


def context():
    """The forkserver context, with :data:`PRELOAD` set (the local engine's one source)."""
    import multiprocessing as mp
    ctx = mp.get_context('forkserver')
    ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def prestart(argv: list[str]) -> bool:
    """Start the server now if ``argv`` (a command line without the program) runs a sweep
    or a tuning on the local pool; a command with ``--scheduler`` (Dask) or ``--help``
    needs none.  Returns whether it started one.  A server that cannot start is left to
    the engine, which reports it when it is made."""
    if not argv or argv[0] not in COMMANDS:
        return False
    if any(a in ('-h', '--help') or a.split('=', 1)[0] == '--scheduler' for a in argv[1:]):
        return False
    from multiprocessing import forkserver
    context()
    try:
        forkserver.ensure_running()
    except OSError:
        return False
    return True
