"""Options and output shared by the subcommands (simulate, run, analyze)."""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from typing import Any

import yaml

from ..core.config import (PARAM_BY_NAME, SuiteConfig, load_config, not_read,
                           preset_names)
from ..core.config.spec import nearest
from ..core.errors import ConfigError, raise_all


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """--preset/--params/--set/--no-dob/--duration/--engine."""
    src = p.add_mutually_exclusive_group()
    src.add_argument('--preset', metavar='NAME',
                     help=f'gains preset: {", ".join(preset_names())}')
    src.add_argument('--params', metavar='FILE', help='ROS parameter file to use instead of '
                     'the package default config/backhoe_dob.yaml')
    p.add_argument('--set', metavar='NAME=VALUE', action='append', default=[],
                   help='override one parameter (YAML value), e.g. --set k0=[50,50,50]')
    p.add_argument('--no-dob', action='store_true', help='CTC alone, without the observer')
    p.add_argument('--duration', type=float, metavar='S', help='sim time to run [s]')
    p.add_argument('--engine', choices=('pinocchio', 'mujoco'), help='plant physics engine')


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``NAME=VALUE`` strings to a dict, values read as YAML."""
    out: dict[str, Any] = {}
    errors = []
    for item in items:
        name, sep, text = item.partition('=')
        if not sep or not name:
            errors.append(ConfigError(f'--set needs NAME=VALUE, got {item!r}'))
        elif name not in PARAM_BY_NAME:
            errors.append(ConfigError(f'--set: unknown parameter {name!r}'
                                      + nearest(name, list(PARAM_BY_NAME))))
        else:
            try:
                out[name] = yaml.safe_load(text)
            except yaml.YAMLError:
                errors.append(ConfigError(f'--set {name}: cannot read value {text!r}'))
    raise_all(errors)
    return out


def config_from_args(args: argparse.Namespace) -> SuiteConfig:
    """The configuration the options describe."""
    overrides = parse_overrides(args.set)
    if args.no_dob:
        overrides['use_dob'] = False
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError(f'--duration must be > 0, got {args.duration}')
        overrides['duration'] = args.duration
    if getattr(args, 'engine', None):
        overrides['engine'] = args.engine
    return load_config(args.params, args.preset, overrides)


def refuse_unread(args: argparse.Namespace, cfg: SuiteConfig, readers: set[str],
                  command: str, refused: dict[str, str] | None = None) -> None:
    """Refuse every ``--set`` that would not take effect in this command's run: a value the
    run does not read (``readers``, :data:`~backhoe_dob.core.config.READERS`), or one read
    only under another setting (``swing_dump.*`` with ``cycle: dig``), one line each;
    ``refused`` names values the command takes another way (``bag_path``: ``--bag``)."""
    errors = []
    for item in args.set:
        name = item.partition('=')[0]
        reason = (refused or {}).get(name) or not_read(PARAM_BY_NAME[name], readers,
                                                        cfg.values)
        if reason:
            errors.append(ConfigError(f'--set {name}: {reason}; {command} would ignore it'))
    raise_all(errors)


def stop_processes(procs, grace: float = 5.0) -> None:
    """SIGINT to each of `procs` (``subprocess.Popen``) still running, then SIGKILL to any
    that has not exited `grace` seconds later; each is waited for."""
    alive = [p for p in procs if p.poll() is None]
    for p in alive:
        p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for p in alive:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def print_json(obj: dict[str, Any]) -> None:
    json.dump(obj, sys.stdout, indent=None)
    sys.stdout.write('\n')


class Progress:
    """A one-line progress bar on a terminal's stderr; silent elsewhere."""

    def __init__(self, label: str, total_s: float, enabled: bool | None = None) -> None:
        self.label = label
        self.total_s = total_s
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._last = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(fraction * 100)
        if pct == self._last:
            return
        self._last = pct
        bar = '#' * (pct // 4)
        sys.stderr.write(f'\r{self.label} [{bar:<25}] {pct:3d}% '
                         f'{fraction * self.total_s:5.1f}/{self.total_s:.1f} s')
        if fraction >= 1.0:
            sys.stderr.write('\n')
        sys.stderr.flush()
