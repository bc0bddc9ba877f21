"""The validated configuration of a run: :class:`SuiteConfig`, built from the parameter
table's rules (:mod:`.table`, :mod:`.spec`) and nothing else."""
from __future__ import annotations

from dataclasses import dataclass, field
import functools
from pathlib import Path
from typing import Any, Mapping
from xml.etree import ElementTree

import numpy as np

from ..errors import ConfigError, raise_all
from ..model.hydraulics import HydraulicParams
from ..model.soil import PayloadParams, SoilParams
from .paths import config_dir
from .spec import JOINT, JOINT_OR_EMPTY, RELATIONS, check, nearest, per_joint
from .table import PARAM_BY_NAME, PARAMS

#: The planar chain's joints (the default joint_names).
PLANAR_NAMES = ('boom', 'stick', 'bucket')


#: URDF joint types that move (Pinocchio keeps them in the model; ``fixed`` ones it folds).
_MOVING = ('revolute', 'continuous', 'prismatic')


@functools.lru_cache(maxsize=16)
def _urdf_joints(path: str, _mtime_ns: int, _size: int) -> tuple[str, ...] | None:
    try:
        root = ElementTree.parse(path).getroot()
    except (ElementTree.ParseError, OSError):
        return None  # the model's own parser says what is wrong with it
    return tuple(j.get('name', '') for j in root.iter('joint') if j.get('type') in _MOVING)


def urdf_joints(path: Path) -> tuple[str, ...] | None:
    """The moving joints a URDF names, in file order (None if it cannot be read)."""
    try:
        stat = path.stat()
    except OSError:
        return None
    return _urdf_joints(str(path), stat.st_mtime_ns, stat.st_size)


def _check_joint_names(names: tuple[str, ...], v: Mapping[str, Any]) -> None:
    """joint_names against the URDF's joints that are not locked, before any per-joint
    vector's length is checked against joint_names: with a wrong joint_names every such
    check would blame a vector that is right for the arm (``kp needs 1 or 1 values``)."""
    urdf = Path(v['urdf_path']) if v['urdf_path'] else config_dir() / 'backhoe.urdf'
    joints = urdf_joints(urdf)
    if joints is None:
        return
    unknown = [j for j in v['locked_joints'] if j not in joints]
    if unknown:
        raise ConfigError(f'locked_joints names {unknown[0]!r}, which is not a moving joint '
                          f'of {urdf.name} ({", ".join(joints)})')
    locked = [j for j in v['locked_joints'] if j not in names]
    moving = [j for j in joints if j not in locked]
    if set(names) != set(moving):
        raise ConfigError(f'joint_names {list(names)} do not match the model\'s moving joints '
                          f'{moving} (locked: {locked})')


def checked_values(values: Mapping[str, Any]) -> tuple[dict[str, Any], tuple[str, ...]]:
    """Every parameter's value (the default where `values` has none) checked by its spec and
    the relations between them, and the joint names the run uses.

    Raises one ConfigError with a line for each bad value: an unknown name (with the nearest
    known one), a value against its own rules; then, if each value is good alone, for
    joint_names that are not the URDF's moving joints, or else for each per-joint vector of
    the wrong length, or for the first two values against a relation.
    """
    errors = [ConfigError(f'unknown parameter {name!r}' + nearest(name, list(PARAM_BY_NAME)))
              for name in sorted(set(values) - set(PARAM_BY_NAME))]
    raw = {p.name: p.default for p in PARAMS}
    raw.update((k, x) for k, x in values.items() if k in PARAM_BY_NAME)
    v: dict[str, Any] = {}
    for p in PARAMS:
        try:
            v[p.name] = check(p, raw[p.name])
        except ConfigError as exc:
            errors.append(exc)
    raise_all(errors)
    names = tuple(v['joint_names'])
    if v['cycle'] == 'dig-swing-dump' and names == PLANAR_NAMES:
        names = ('swing', *names)  # the whole cycle swings: the planar chain gains the swing
    _check_joint_names(names, v)
    for p in PARAMS:
        # the loop's per-joint vectors; another node checks its own with its joints
        if p.length in (JOINT, JOINT_OR_EMPTY) and p.reader in ('offline', 'nodes', 'realtime'):
            try:
                check(p, v[p.name], len(names))
            except ConfigError as exc:
                errors.append(exc)
    raise_all(errors)
    for relation in RELATIONS:
        relation.check(v)
    if v['cycle'] == 'dig-swing-dump':
        if 'swing' not in names:
            raise ConfigError(f'cycle dig-swing-dump swings the arm: joint_names must name '
                              f'the swing too, got {list(names)}')
        if v['engine'] != 'pinocchio':
            raise ConfigError('cycle dig-swing-dump needs engine: pinocchio (the MuJoCo plant '
                              'carries no payload)')
    return v, names


@dataclass(frozen=True)
class SwingDump:
    """Timing and poses of the ``dig-swing-dump`` cycle (``swing_dump.*``, validated).

    A run starts at rest in the carry pose (the dig's last waypoint) with the swing at 0:
    with ``tare``, an empty swing out and back first; then ``cycles`` times: transit to the
    first dig waypoint, the dig of ``cycle_times``/``cycle_waypoints``, the loaded swing
    out, the dump (move to ``dump_pose``, hold, move back) and the swing back.  The lists
    ``swing_angles``, ``swing_times`` and ``carry_poses`` vary them per loaded cycle (in
    turn, repeated); with ``carry_poses`` each cycle first lifts to its own carry pose.
    """

    swing_angle: float
    swing_time: float
    dump_pose: tuple[float, float, float]
    dump_time: float
    dump_hold: float
    transit_time: float
    cycles: int
    tare: bool
    #: per loaded cycle in turn (repeated); empty = swing_angle / swing_time / the dig's end
    swing_angles: tuple[float, ...] = ()
    swing_times: tuple[float, ...] = ()
    carry_poses: tuple[float, ...] = ()  # flat (x, z, phi) triples

    def __post_init__(self) -> None:
        if len(self.carry_poses) % 3:
            raise ConfigError(f'swing_dump.carry_poses needs (x, z, bucket angle) triples, '
                              f'got {len(self.carry_poses)} values')
        if any(a * self.swing_angle <= 0.0 for a in self.swing_angles):
            raise ConfigError(f'swing_dump.swing_angles {list(self.swing_angles)} must all '
                              f'swing the way swing_angle ({self.swing_angle}) does')

    @staticmethod
    def _nth(values, c: int):
        return values[(c - 1) % len(values)]

    def angle(self, c: int) -> float:
        """Swing angle of loaded cycle ``c`` (1, 2, ...) [rad]."""
        return self._nth(self.swing_angles, c) if self.swing_angles else self.swing_angle

    def time(self, c: int) -> float:
        """Duration of each swing of loaded cycle ``c`` [s]."""
        return self._nth(self.swing_times, c) if self.swing_times else self.swing_time

    def carry(self, c: int) -> tuple[float, float, float] | None:
        """Carry pose of loaded cycle ``c`` (None: the dig's last waypoint)."""
        if not self.carry_poses:
            return None
        k = (c - 1) % (len(self.carry_poses) // 3)
        return tuple(self.carry_poses[3 * k:3 * k + 3])

    def cycle_duration(self, dig_duration: float, c: int = 1) -> float:
        """Loaded cycle ``c``, transit to swing back [s]."""
        lift = self.transit_time if self.carry_poses else 0.0
        return (self.transit_time + dig_duration + lift + 2.0 * self.time(c)
                + 2.0 * self.dump_time + self.dump_hold)

    def duration(self, dig_duration: float) -> float:
        """The whole run's reference: tare swings and every cycle [s]."""
        tare = 2.0 * self.swing_time if self.tare else 0.0
        if not self.swing_times:  # every cycle alike (as before the per-cycle lists)
            return tare + self.cycles * self.cycle_duration(dig_duration)
        return tare + sum(self.cycle_duration(dig_duration, c)
                          for c in range(1, self.cycles + 1))


@dataclass(frozen=True)
class SuiteConfig:
    """The whole suite's configuration, validated.

    Build it with :func:`~.files.load_config` or :meth:`from_values` (a flat
    ``{name: value}`` mapping of the table's names; missing names take their defaults).
    ``values`` holds every parameter's checked value (per-joint vectors as given, 1 or n).
    """

    values: Mapping[str, Any] = field(repr=False)
    preset: str
    joint_names: tuple[str, ...]
    urdf_path: Path
    locked_joints: tuple[str, ...]
    dt: float
    mode: str
    nominal_mass_scale: np.ndarray
    nominal_inertia_scale: np.ndarray
    integrator: str
    engine: str
    duration: float
    settle_time: float
    position_noise: float
    velocity_noise: float
    seed: int
    command_timeout: float
    exit_when_done: bool
    wait_for_subscribers: int
    start_gate: bool
    soil: SoilParams
    cycle_times: tuple[float, ...]
    cycle_waypoints: tuple[tuple[float, float, float], ...]
    sample_period: float
    kp: np.ndarray
    kd: np.ndarray
    torque_limit: np.ndarray | None
    use_dob: bool
    estimate_timeout: float
    estimate_fade_time: float
    state_timeout: float
    hold_pauses_plan: bool
    k0: np.ndarray
    observer_form: str
    kernels: str
    cycle: str
    swing_dump: SwingDump
    payload: PayloadParams
    actuation: str = 'ideal'
    hydraulics: HydraulicParams = field(default_factory=HydraulicParams)

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> SuiteConfig:
        """Validate a flat mapping of parameter names to values (missing: the defaults)."""
        v, names = checked_values(values)
        n = len(names)
        urdf_path = Path(v['urdf_path']) if v['urdf_path'] else config_dir() / 'backhoe.urdf'

        def joints(name: str) -> np.ndarray:
            return np.array(per_joint(v[name], n), dtype=float)

        wp = v['cycle_waypoints']
        return cls(
            values=v,
            preset=v['preset'],
            joint_names=names,
            urdf_path=urdf_path,
            # rcl passes an empty list in a parameter file on as "not set", so a node could
            # not be told locked_joints: []; naming a joint in joint_names frees it instead
            locked_joints=tuple(j for j in v['locked_joints'] if j not in names),
            dt=v['dt'], mode=v['mode'],
            nominal_mass_scale=joints('nominal_mass_scale'),
            nominal_inertia_scale=joints('nominal_inertia_scale'),
            integrator=v['integrator'], engine=v['engine'], duration=v['duration'],
            settle_time=v['settle_time'], position_noise=v['position_noise'],
            velocity_noise=v['velocity_noise'], seed=v['seed'],
            command_timeout=v['command_timeout'], exit_when_done=v['exit_when_done'],
            wait_for_subscribers=v['wait_for_subscribers'], start_gate=v['start_gate'],
            soil=SoilParams(**{k[5:]: (tuple(x) if isinstance(x, list) else x)
                               for k, x in v.items() if k.startswith('soil.')}),
            cycle_times=tuple(v['cycle_times']),
            cycle_waypoints=tuple(tuple(wp[i:i + 3]) for i in range(0, len(wp), 3)),
            sample_period=v['sample_period'],
            kp=joints('kp'), kd=joints('kd'),
            torque_limit=joints('torque_limit') if v['torque_limit'] else None,
            use_dob=v['use_dob'], estimate_timeout=v['estimate_timeout'],
            estimate_fade_time=v['estimate_fade_time'], state_timeout=v['state_timeout'],
            hold_pauses_plan=v['hold_pauses_plan'],
            k0=joints('k0'), observer_form=v['observer_form'], kernels=v['kernels'],
            cycle=v['cycle'],
            swing_dump=SwingDump(**{k[11:]: (tuple(x) if isinstance(x, list) else x)
                                    for k, x in v.items() if k.startswith('swing_dump.')}),
            payload=PayloadParams(**{k[8:]: (tuple(x) if isinstance(x, list) else x)
                                     for k, x in v.items() if k.startswith('payload.')}),
            actuation=v['actuation'],
            hydraulics=HydraulicParams(**{k[11:]: (tuple(x) if isinstance(x, list) else x)
                                          for k, x in v.items()
                                          if k.startswith('hydraulics.')}),
        )

    def replace(self, **changes: Any) -> SuiteConfig:
        """A copy with some parameters changed (validated again)."""
        values = dict(self.values)
        values.update(changes)
        return SuiteConfig.from_values(values)

    @property
    def cycle_duration(self) -> float:
        """End of the planned reference [s]: the dig, or every phase of dig-swing-dump."""
        if self.cycle == 'dig-swing-dump':
            return self.swing_dump.duration(self.cycle_times[-1])
        return self.cycle_times[-1]

    @property
    def run_duration(self) -> float:
        """Sim time of a run [s]: ``duration`` or the cycle plus ``settle_time``."""
        return self.duration if self.duration > 0 else self.cycle_duration + self.settle_time

    @property
    def run_steps(self) -> int:
        """Steps of a run: :attr:`run_duration` in whole ``dt``s (the plant's, the offline
        loop's, and what a lockstep bag must hold an answer for)."""
        return int(round(self.run_duration / self.dt))


