"""The suite's configuration.

- :mod:`.spec`: what a parameter is (:class:`ParamSpec`: type, bounds, shape, who reads it,
  whether it may change at run time) and the rules between parameters;
- :mod:`.table`: every parameter of the suite, one spec each (the one source of each rule);
- :mod:`.suite`: :class:`SuiteConfig`, the validated configuration of a run;
- :mod:`.files`: parameter files, presets and overrides resolved as a node resolves them;
- :mod:`.paramfile`: YAML and ``-p`` values typed and merged the way rcl does it;
- :mod:`.paths`: the package's config folder and presets.
"""
from ..errors import ConfigError
from .files import load_config, read_params_file
from .paths import DEFAULT_PARAMS_FILE, config_dir, preset_names, preset_path, share_dir
from .spec import KINDS, NODES, READERS, SHARED, ParamSpec, kind_of, not_read
from .suite import PLANAR_NAMES, SuiteConfig, SwingDump
from .table import CYCLES, PARAM_BY_NAME, PARAMS, node_params

__all__ = ['CYCLES', 'DEFAULT_PARAMS_FILE', 'KINDS', 'NODES', 'PARAM_BY_NAME', 'PARAMS',
           'PLANAR_NAMES', 'READERS', 'SHARED', 'ConfigError', 'ParamSpec', 'SuiteConfig',
           'SwingDump', 'config_dir', 'kind_of', 'load_config', 'node_params', 'not_read',
           'preset_names', 'preset_path', 'read_params_file', 'share_dir']
