"""Parameter files, presets and overrides resolved into a :class:`SuiteConfig`, as a node
would resolve them."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from ..errors import ConfigError, raise_all
from . import paramfile
from .paths import DEFAULT_PARAMS_FILE, config_dir, preset_path
from .spec import SHARED, nearest
from .suite import SuiteConfig
from .table import PARAM_BY_NAME


#: Parameters rclpy declares on every node (not the suite's: a file may set them).
ROS_OWN = ('use_sim_time', 'start_type_description_service')


def ros_own(name: str) -> bool:
    """Whether `name` is one of rclpy's own parameters (or a ``qos_overrides.`` one)."""
    return name in ROS_OWN or name.startswith('qos_overrides.')


def read_params_file(path: str | Path) -> dict[str, Any]:
    """Flat ``{name: value}`` from a ROS parameter file (``node: ros__parameters: ...``).

    Values are typed as rcl types them (:mod:`.paramfile`), so ``1e-3`` is a number here as
    it is in a node. Blocks are merged in file order; a name given in the block of a node it
    does not belong to is an error, so a typo cannot silently configure nothing (one line
    for each such name). ``/**`` (or any wildcard) blocks may hold every node's parameters;
    rclpy's own (``use_sim_time``, ``qos_overrides.*``) are skipped.
    """
    values: dict[str, Any] = {}
    errors = []
    for node, params in paramfile.load(path).items():
        node_name = node.rsplit('/', 1)[-1]
        for name, val in params.items():
            if ros_own(name):
                continue
            spec = PARAM_BY_NAME.get(name)
            if spec is None:
                errors.append(ConfigError(f'{path}: unknown parameter {name!r} in block '
                                          f'{node!r}' + nearest(name, list(PARAM_BY_NAME))))
            elif '*' not in node and spec.node not in (SHARED, node_name):
                errors.append(ConfigError(f'{path}: parameter {name!r} belongs to {spec.node}, '
                                          f'not {node_name}'))
            else:
                values[name] = val
    raise_all(errors)
    return values


def load_config(params_file: str | Path | None = None, preset: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> SuiteConfig:
    """The suite's configuration: package defaults, then a params file, preset, overrides.

    Parameters
    ----------
    params_file : path, optional
        A ROS parameter file; default the package's ``config/backhoe_dob.yaml``.
    preset : str, optional
        Name of a preset in ``config/presets`` applied on top.
    overrides : mapping, optional
        Flat ``{name: value}`` applied last.
    """
    values = read_params_file(params_file or config_dir() / DEFAULT_PARAMS_FILE)
    preset = preset or values.get('preset') or (overrides or {}).get('preset')
    if preset:
        values.update(read_params_file(preset_path(preset)))
        values['preset'] = preset
    if overrides:
        values.update(overrides)
    return SuiteConfig.from_values(values)
