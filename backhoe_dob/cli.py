"""``backhoe-dob``: the command line of the suite.

Each subcommand lives in ``backhoe_dob.commands.<name>`` with ``add_arguments(parser)`` and
``run(args) -> int``.  Any error a user can act on is one line on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from .core.errors import BackhoeError

COMMANDS = {
    'simulate': 'Run the dig cycle offline (no ROS) and print the Table 3 errors',
    'run': 'Start the four nodes as processes over DDS and print the same table',
    'analyze': 'Table 3 errors, plots and CSV from a recorded bag',
    'replay': 'Republish a recorded bag with its timing',
    'reindex': 'Repair a bag whose recorder died: summary, index and metadata.yaml',
    'frontend': 'WebSocket gateway and live web page for operators',
    'sweep': 'Many dig cycles over a grid or sampled design, local or on Dask',
    'tune': 'Search the gains for an objective over a robustness set (Optuna)',
}


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (exit 2)."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse API
        self.exit(2, f'{self.prog}: error: {message}\n')


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Every subcommand's parser; with ``command``, only that one's arguments and the
    others by name and help (``''``: none's, for the top-level help and usage errors), so
    a command imports its own module and not all eight: their imports took 1.1 s before
    any command ran."""
    parser = _Parser(prog='backhoe-dob', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)
    for name, help_text in COMMANDS.items():
        module_name = f'backhoe_dob.commands.{name}'
        if command is not None and name != command:
            if importlib.util.find_spec(module_name) is not None:
                sub.add_parser(name, help=help_text, description=help_text)
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # subcommand not part of this build
            raise
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from .sweep.forkserver import prestart
    prestart(argv)  # a sweep's workers import the simulator while the parser is built
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else '')
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except BackhoeError as exc:
        for line in exc.lines():
            print(f'backhoe-dob {args.command}: error: {line}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'backhoe-dob {args.command}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == '__main__':
    sys.exit(main())
