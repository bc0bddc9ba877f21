"""ROS parameters of a node, declared from the core's parameter table and validated by it.

Every parameter of :data:`backhoe_dob.core.config.PARAMS` that belongs to the node (or to
all nodes) is declared with a ``ParameterDescriptor`` (description, range, read-only for
structure).  Values are validated by building a :class:`SuiteConfig` from them, at
start-up and for every run-time change, so a node and an offline run accept exactly the
same values.  A ``preset`` parameter applies the preset file on top of the parameter file,
as ``backhoe-dob simulate --preset`` does.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

import yaml

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.config import (PARAM_BY_NAME, ConfigError, SuiteConfig, node_params,
                           preset_path, read_params_file)
from ..core.errors import BackhoeError


def _descriptor(spec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only,
                            dynamic_typing=True)
    if spec.min_value is not None or spec.max_value is not None:
        lo = spec.min_value if spec.min_value is not None else -1e300
        hi = spec.max_value if spec.max_value is not None else 1e300
        if isinstance(spec.default, bool):
            pass
        elif isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(min(hi, 2**62)),
                                            step=0)]
        elif isinstance(spec.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                         to_value=float(hi), step=0.0)]
    return d


def _value(spec, value: Any) -> Any:
    """A parameter value as the core expects it (NOT_SET / empty list -> default)."""
    if value is None:
        return spec.default
    if hasattr(value, 'tolist'):
        return value.tolist()
    return list(value) if isinstance(value, (tuple,)) else value


class NodeParameters:
    """Declare, validate and watch one node's parameters.

    Parameters
    ----------
    node : rclpy.node.Node
    node_name : str
        Block of the parameter table (``'plant_node'`` ...).
    on_change : callable, optional
        Called with the new :class:`SuiteConfig` after an accepted run-time change.
    check : callable, optional
        Further validation of a candidate configuration (raise ``BackhoeError``), run at
        start-up and for every run-time change, e.g. that the dig cycle is reachable.

    Raises
    ------
    ConfigError
        An invalid start-up value (the node should exit with one line).
    """

    def __init__(self, node: Node, node_name: str,
                 on_change: Callable[[SuiteConfig], None] | None = None,
                 check: Callable[[SuiteConfig], None] | None = None) -> None:
        self.node = node
        self.specs = node_params(node_name)
        values: dict[str, Any] = {}
        for spec in self.specs:
            default = None if spec.default == [] else spec.default
            try:
                p = node.declare_parameter(spec.name, default, _descriptor(spec))
            except ParameterException as exc:
                raise ConfigError(f'parameter {spec.name}: {exc}') from None
            values[spec.name] = _value(spec, p.value)
        preset = values.get('preset') or ''
        if preset:
            mine = {s.name for s in self.specs}
            overlay = {k: v for k, v in read_params_file(preset_path(preset)).items()
                       if k in mine}
            values.update(overlay)
            writable = [Parameter(k, value=v) for k, v in overlay.items()
                        if not PARAM_BY_NAME[k].read_only]
            if writable:
                node.set_parameters(writable)
        self.config = SuiteConfig.from_values(values)
        self._check = check
        if check is not None:
            check(self.config)
        self._on_change = on_change
        node.add_on_set_parameters_callback(self._validate)
        if on_change is not None:
            node.add_post_set_parameters_callback(self._applied)

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            spec = PARAM_BY_NAME.get(p.name)
            if spec is None or spec not in self.specs:
                continue  # e.g. use_sim_time: not ours
            if p.type_ == Parameter.Type.NOT_SET:
                # rclpy would undeclare it: gone from get/list and refused by every later set
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} cannot be unset; give it a value')
            changes[p.name] = _value(spec, p.value)
        if not changes:
            return SetParametersResult(successful=True)
        try:
            candidate = self.config.replace(**changes)
            if self._check is not None:
                self._check(candidate)
            self._pending = candidate
        except BackhoeError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _applied(self, params: list[Parameter]) -> None:
        pending = getattr(self, '_pending', None)
        if pending is not None:
            self.config = pending
            self._pending = None
            self._on_change(pending)


def check_params_files(argv: list[str] | None) -> None:
    """Fail fast, in one line, on a ``--params-file`` rcl would reject with a traceback.

    rclpy.init raises ``RCLError`` (after rcl logs its own line) for a missing or
    unparsable file; checking first gives one clear line and exit code 2.
    """
    args = list(sys.argv if argv is None else argv)
    for i, arg in enumerate(args):
        if arg == '--params-file' and i + 1 < len(args):
            path = Path(args[i + 1])
            problem = None
            if not path.is_file():
                problem = f'parameter file not found: {path}'
            else:
                try:
                    doc = yaml.safe_load(path.read_text())
                except (yaml.YAMLError, UnicodeDecodeError) as exc:
                    problem = f'cannot parse parameter file {path}: ' + (
                        str(exc).splitlines() or [type(exc).__name__])[0]
                else:
                    if not isinstance(doc, dict):
                        problem = f'parameter file {path} must map node names to ' \
                                  'ros__parameters'
            if problem:
                print(f'configuration error: {problem}', file=sys.stderr, flush=True)
                raise SystemExit(2)
