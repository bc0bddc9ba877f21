"""Run one call in a forked child and say how it ended: for tests of code that may crash.

The compiled kernels' memory-safety regression tests (test/core/test_kernels_safety.py) and
the sanitize tier's fuzz (test/sanitize/) call each hostile case here, so a case that
crashes fails its test instead of killing pytest, and a sanitizer report is seen even when
the process survives it.

The child runs ``fn()``, writes how it ended (returned, or raised: the exception's class and
message) to a pipe and leaves with ``os._exit(0)``; its stderr goes to a file the parent
reads.  The parent classifies: ``returned``/``raised`` (the child exited 0), ``signal``
(killed: SIGSEGV, SIGABRT, SIGALRM = timed out), ``exit`` (another exit status, e.g.
AddressSanitizer's 1).  Unix only (fork).
"""
from __future__ import annotations

from dataclasses import dataclass
import os
import signal
import tempfile
from typing import Any, Callable

#: Lines a sanitizer writes when it finds something (ASan, UBSan, LSan, their CHECKs).
SANITIZER_MARKS = ('ERROR: AddressSanitizer', 'AddressSanitizer:', 'runtime error:',
                   'UndefinedBehaviorSanitizer', 'ERROR: LeakSanitizer')


def sanitizer_report(stderr: str) -> str:
    """The first sanitizer line of ``stderr``, or ''."""
    for line in stderr.splitlines():
        if any(mark in line for mark in SANITIZER_MARKS):
            return line.strip()
    return ''


@dataclass
class Outcome:
    """How a forked call ended."""

    status: str       # 'returned', 'raised', 'signal' or 'exit'
    exc_type: str     # raised: the exception's class name ('' otherwise)
    message: str      # raised: its message; signal: the signal's name; exit: the status
    stderr: str       # what the child wrote to stderr

    @property
    def clean(self) -> bool:
        """Ended normally (a result or a Python exception) with no sanitizer report."""
        return self.status in ('returned', 'raised') and not sanitizer_report(self.stderr)

    def describe(self) -> str:
        head = {'returned': 'returned', 'raised': f'raised {self.exc_type}: {self.message}',
                'signal': f'killed by {self.message}',
                'exit': f'exited with status {self.message}'}[self.status]
        report = sanitizer_report(self.stderr)
        return head + (f' [{report}]' if report else '')


def _child(fn: Callable[[], Any], w: int, err: int, timeout: float) -> None:
    try:
        import faulthandler
        faulthandler.disable()  # pytest's writes to its own copy of stderr, not to ours
        os.dup2(err, 2)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)  # a hang ends as SIGALRM
        signal.alarm(max(1, int(timeout)))
        try:
            fn()
            msg = 'returned\n\n'
        except BaseException as exc:  # noqa: B902 - everything is an outcome here
            msg = f'raised\n{type(exc).__name__}\n{exc}'
        os.write(w, msg.encode('utf-8', 'replace')[:16000])
    finally:
        os._exit(0)


def run_forked(fn: Callable[[], Any], timeout: float = 60.0) -> Outcome:
    """``fn()`` in a forked child, killed after ``timeout`` s; how it ended."""
    r, w = os.pipe()
    with tempfile.TemporaryFile() as err:
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            os.close(r)
            _child(fn, w, err.fileno(), timeout)
        os.close(w)
        chunks = []
        with os.fdopen(r, 'rb') as pipe:
            while True:
                data = pipe.read(65536)
                if not data:
                    break
                chunks.append(data)
        _, status = os.waitpid(pid, 0)
        err.seek(0)
        stderr = err.read().decode('utf-8', 'replace')
    text = b''.join(chunks).decode('utf-8', 'replace')
    if os.WIFSIGNALED(status):
        return Outcome('signal', '', signal.Signals(os.WTERMSIG(status)).name, stderr)
    code = os.WEXITSTATUS(status)
    if code != 0 or not text:
        return Outcome('exit', '', str(code), stderr)
    kind, exc_type, message = (text.split('\n', 2) + ['', ''])[:3]
    return Outcome(kind, exc_type, message, stderr)
