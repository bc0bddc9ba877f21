"""The suite's configuration: the parameter table, its validation, parameter files, presets."""
from .suite import (CYCLES, DEFAULT_PARAMS_FILE, KINDS, NODES, PARAM_BY_NAME, PARAMS,
                    PLANAR_NAMES, SHARED, ConfigError, ParamSpec, SuiteConfig, SwingDump,
                    config_dir, kind_of, load_config, node_params, preset_names, preset_path,
                    read_params_file, share_dir)

__all__ = ['CYCLES', 'DEFAULT_PARAMS_FILE', 'KINDS', 'NODES', 'PARAM_BY_NAME', 'PARAMS',
           'PLANAR_NAMES', 'SHARED', 'ConfigError', 'ParamSpec', 'SuiteConfig', 'SwingDump',
           'config_dir', 'kind_of', 'load_config', 'node_params', 'preset_names',
           'preset_path', 'read_params_file', 'share_dir']
