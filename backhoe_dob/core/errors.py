"""Errors the core raises: each carries one line a user can act on."""
from __future__ import annotations


class BackhoeError(Exception):
    """Base of every error backhoe_dob reports to a user as one line."""


class ConfigError(BackhoeError, ValueError):
    """A configuration value, file or preset is invalid; the message names it."""


class KinematicsError(BackhoeError, ValueError):
    """A requested bucket pose is out of reach or outside the joint limits."""


class InputError(BackhoeError, ValueError):
    """A state, command or estimate handed to the core is unusable (non-finite, wrong size)."""
