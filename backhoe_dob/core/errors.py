"""Errors the core raises: each carries one line a user can act on."""
from __future__ import annotations


class BackhoeError(Exception):
    """Base of every error backhoe_dob reports to a user as one line (one line per bad
    value where several are reported at once: :meth:`lines`)."""

    def lines(self) -> list[str]:
        """The message as the lines to print, each complete on its own."""
        return [' '.join(line.split()) for line in str(self).splitlines() if line.strip()] \
            or [type(self).__name__]


class ConfigError(BackhoeError, ValueError):
    """A configuration value, file or preset is invalid; the message names it (a line per
    value when several are: :func:`raise_all`)."""


def raise_all(errors: list[ConfigError]) -> None:
    """Raise one ConfigError holding every message of `errors` (a line each), if any."""
    if len(errors) == 1:
        raise errors[0]
    if errors:
        raise ConfigError('\n'.join(str(e) for e in errors))


class KinematicsError(BackhoeError, ValueError):
    """A requested bucket pose is out of reach or outside the joint limits."""


class InputError(BackhoeError, ValueError):
    """A state, command or estimate handed to the core is unusable (non-finite, wrong size)."""
