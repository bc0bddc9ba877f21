"""Where the package's data is: the config folder (URDF, parameter file, presets)."""
from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError

PACKAGE_DIR = Path(__file__).resolve().parents[2]
DEFAULT_PARAMS_FILE = 'backhoe_dob.yaml'


def share_dir() -> Path:
    """The package's data folder (config/, launch/): source tree or ament install."""
    src = PACKAGE_DIR.parent / 'config'
    if src.is_dir():
        return PACKAGE_DIR.parent
    try:  # installed with colcon: share/backhoe_dob
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('backhoe_dob'))
    except Exception:  # noqa: BLE001 - any failure means: not installed that way
        return PACKAGE_DIR.parent


def config_dir() -> Path:
    """Folder holding backhoe.urdf, backhoe_dob.yaml and presets/."""
    return share_dir() / 'config'


def preset_names() -> list[str]:
    """Presets shipped in config/presets/."""
    return sorted(p.stem for p in (config_dir() / 'presets').glob('*.yaml'))


def preset_path(name: str) -> Path:
    """Path of a shipped preset, or a ConfigError listing the known ones."""
    path = config_dir() / 'presets' / f'{name}.yaml'
    if not path.is_file():
        raise ConfigError(f'unknown preset {name!r}; known: {", ".join(preset_names())}')
    return path
