"""The example commands of the README and docs/, as the tests run them.

An example is a line of a fenced ```sh block (continuation lines joined, ``#`` comments
dropped). `test_docs.py` runs the ``backhoe-dob`` ones and `test_ros2_cli.py` the ``ros2``
and ``colcon`` ones; both fail when the docs hold an example they do not know, so a new or
changed example cannot go untested.
"""
from __future__ import annotations

from pathlib import Path
import re

from rosproc import REPO_ROOT

DOCS = [REPO_ROOT / 'README.md', *sorted((REPO_ROOT / 'docs').glob('*.md'))]

#: The pages whose examples these tests run: the README and what it was split into, plus
#: the pages whose examples are single-machine commands. Not run here: bags.md and
#: sweeps.md (synopses with placeholders, sweeps of minutes; their owners' tests run the
#: commands) and deployment.md (two hosts, SROS2: test/net runs it in network namespaces).
RUN = [REPO_ROOT / 'README.md', *(REPO_ROOT / 'docs' / f'{name}.md' for name in (
    'method', 'results', 'parameters', 'cli', 'ros2', 'logs', 'frontends', 'faults', 'speed',
    'limits', 'layout', 'kernels', 'realtime'))]

#: The set-up commands: `make test` is this suite (and builds the kernels, `make kernels`),
#: `make demo` is `run` plus `analyze`, `make sanitize` is test/core and test/sanitize
#: against the sanitizer build of the kernels.
SETUP = ('make demo', 'make test', 'make kernels', 'make sanitize')


def _strip_comment(line: str) -> str:
    """The command without a trailing ``# comment`` (a ``#`` outside quotes, after a space)."""
    out, quote = [], None
    for i, c in enumerate(line):
        if quote:
            quote = None if c == quote else quote
        elif c in '\'"':
            quote = c
        elif c == '#' and (i == 0 or line[i - 1].isspace()):
            break
        out.append(c)
    return ''.join(out).strip()


def examples(paths=RUN) -> list[tuple[str, str]]:
    """``(file name, command)`` for every example line, in document order."""
    out = []
    for path in paths:
        text = Path(path).read_text()
        for block in re.findall(r'```sh\n(.*?)```', text, flags=re.S):
            joined = re.sub(r'\\\n\s*', ' ', block)
            for line in joined.splitlines():
                cmd = _strip_comment(line)
                if cmd:
                    out.append((Path(path).name, ' '.join(cmd.split())))
    return out


def kind(command: str) -> str:
    """``setup``, ``cli`` (backhoe-dob), ``ros2`` (ros2/colcon/source) or ``unknown``."""
    if command in SETUP:
        return 'setup'
    if command.startswith(('.venv/bin/python -m backhoe_dob.cli ', 'backhoe-dob ')):
        return 'cli'
    if command.startswith(('ros2 ', 'colcon ', 'source ')):
        return 'ros2'
    if command.startswith('BACKHOE_ROS2_ENV='):
        return 'pytest'  # how to run these very tests
    return 'unknown'
