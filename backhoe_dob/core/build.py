"""The objects of a run, built from a :class:`SuiteConfig`: models, plant, plan, controller,
observer.

The nodes and the offline simulator both call these factories, so a ROS graph and an
offline run are made of identical objects (the lockstep == offline test rests on it).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .config import SuiteConfig
from .control.controller import ComputedTorqueController
from .control.observer import DisturbanceObserver
from .control.trajectory import DigCycle, ReferenceTable, SwingDumpCycle
from .errors import ConfigError
from .model.backhoe import BackhoeModel
from .model.soil import SoilModel
from .sim.plant import Plant

Array = NDArray[np.float64]

__all__ = ['cycle_start_pose', 'initial_position', 'make_controller', 'make_cycle',
           'make_dig_cycle', 'make_force_loop', 'make_hydraulic_model', 'make_hydraulic_plant',
           'make_nominal_model', 'make_observer', 'make_plant', 'make_reference',
           'make_sampler', 'make_true_model']


def _check_names(model: BackhoeModel, cfg: SuiteConfig) -> None:
    if tuple(model.joint_names) != tuple(cfg.joint_names):
        raise ConfigError(f'joint_names {list(cfg.joint_names)} do not match the model\'s '
                          f'moving joints {list(model.joint_names)} (locked: '
                          f'{list(cfg.locked_joints)})')


def make_true_model(cfg: SuiteConfig) -> BackhoeModel:
    """The plant's model: the URDF as it is."""
    model = BackhoeModel(cfg.urdf_path, locked_joints=cfg.locked_joints)
    _check_names(model, cfg)
    return model


def make_nominal_model(cfg: SuiteConfig) -> BackhoeModel:
    """The controller's and observer's model: the URDF with the estimated-parameter scales."""
    model = BackhoeModel(cfg.urdf_path, locked_joints=cfg.locked_joints,
                         mass_scale=cfg.nominal_mass_scale,
                         inertia_scale=cfg.nominal_inertia_scale)
    _check_names(model, cfg)
    return model


def make_plant(cfg: SuiteConfig, model: BackhoeModel | None = None) -> Plant:
    """Plant on the true model, reset at the start of the dig cycle: on valves with
    ``actuation: hydraulic`` (:func:`make_hydraulic_plant`)."""
    if cfg.actuation == 'hydraulic':
        return make_hydraulic_plant(cfg, model)
    model = model or make_true_model(cfg)
    if cfg.engine != 'pinocchio':
        from .sim.mujoco_plant import MujocoPlant  # optional engine, imported on demand
        plant: Plant = MujocoPlant(cfg, model)
    else:
        plant = Plant(model, SoilModel(cfg.soil), dt=cfg.dt, integrator=cfg.integrator,
                      position_noise=cfg.position_noise, velocity_noise=cfg.velocity_noise,
                      seed=cfg.seed, kernels=cfg.kernels,
                      payload=cfg.payload if cfg.cycle == 'dig-swing-dump' else None)
    plant.reset(initial_position(cfg, model))
    return plant


def cycle_start_pose(cfg: SuiteConfig) -> tuple[float, float, float]:
    """The bucket pose (x, z, phi) where the cycle starts, at rest, the swing at 0: the
    dig's first waypoint, or for dig-swing-dump the carry pose (the dig's last waypoint)."""
    return tuple(cfg.cycle_waypoints[-1 if cfg.cycle == 'dig-swing-dump' else 0])


def initial_position(cfg: SuiteConfig, model: BackhoeModel) -> Array:
    """Joint angles where the cycle starts, at rest (:func:`cycle_start_pose`)."""
    q = np.zeros(model.nv)
    q[list(model.planar_indices)] = model.planar_inverse(*cycle_start_pose(cfg))
    return q


def make_dig_cycle(cfg: SuiteConfig, model: BackhoeModel | None = None) -> DigCycle:
    """The planned dig cycle of the configuration."""
    return DigCycle(model or make_nominal_model(cfg), cfg.cycle_times, cfg.cycle_waypoints)


def make_cycle(cfg: SuiteConfig, model: BackhoeModel | None = None
               ) -> DigCycle | SwingDumpCycle:
    """The planned cycle of the configuration: ``dig`` or ``dig-swing-dump``."""
    if cfg.cycle == 'dig-swing-dump':
        return SwingDumpCycle(model or make_nominal_model(cfg), cfg.cycle_times,
                              cfg.cycle_waypoints, cfg.swing_dump)
    return make_dig_cycle(cfg, model)


def make_reference(cfg: SuiteConfig, model: BackhoeModel | None = None) -> ReferenceTable:
    """The sampled reference the trajectory node publishes."""
    return make_cycle(cfg, model).table(cfg.sample_period)


def make_sampler(cfg: SuiteConfig, table: ReferenceTable):
    """The controller's interpolator of a reference table, on the configured kernels."""
    return table.sampler(kernels=cfg.kernels)


def make_controller(cfg: SuiteConfig, model: BackhoeModel | None = None
                    ) -> ComputedTorqueController:
    """CTC on the nominal model; limits from the config or the URDF."""
    model = model or make_nominal_model(cfg)
    limit = cfg.torque_limit if cfg.torque_limit is not None else model.effort_limit
    return ComputedTorqueController(model, kp=cfg.kp, kd=cfg.kd, torque_limit=limit,
                                    use_dob=cfg.use_dob, kernels=cfg.kernels)


def make_observer(cfg: SuiteConfig, model: BackhoeModel | None = None) -> DisturbanceObserver:
    """Disturbance observer on the nominal model."""
    return DisturbanceObserver(model or make_nominal_model(cfg), k0=cfg.k0,
                               form=cfg.observer_form, kernels=cfg.kernels)


# -- hydraulic actuation (docs/hydraulics.md) -------------------------------------------
def make_hydraulic_model(cfg: SuiteConfig, model: BackhoeModel):
    """The actuators of ``model``'s joints from ``hydraulics.*``."""
    from .model.hydraulics import HydraulicModel
    return HydraulicModel(cfg.hydraulics, model)


def make_hydraulic_plant(cfg: SuiteConfig, model: BackhoeModel | None = None,
                         hydraulics=None):
    """The plant on valves (``actuation: hydraulic``), reset at the start of the cycle with
    the pressures that hold the arm there; ``hydraulics``: its actuators, if already built
    on ``model`` (:func:`make_hydraulic_model`)."""
    from .sim.hydraulic_plant import HydraulicPlant
    if cfg.engine != 'pinocchio':
        raise ConfigError('actuation hydraulic needs engine: pinocchio')
    if cfg.integrator != 'rk4':
        raise ConfigError('actuation hydraulic integrates by RK4 substeps: integrator '
                          f'{cfg.integrator} is for ideal actuation')
    model = model or make_true_model(cfg)
    hyd = hydraulics if hydraulics is not None else make_hydraulic_model(cfg, model)
    plant = HydraulicPlant(model, SoilModel(cfg.soil), hyd,
                           dt=cfg.dt, position_noise=cfg.position_noise,
                           velocity_noise=cfg.velocity_noise, seed=cfg.seed,
                           payload=cfg.payload if cfg.cycle == 'dig-swing-dump' else None,
                           kernels=cfg.kernels)
    plant.reset(initial_position(cfg, model))
    return plant


def make_force_loop(cfg: SuiteConfig, model: BackhoeModel | None = None, hydraulics=None):
    """The inner force loop on the nominal model's actuators (friction at the nominal
    scale); ``hydraulics``: those actuators, if already built on ``model``."""
    from .control.hydraulic_control import ForceLoop
    model = model or make_nominal_model(cfg)
    h = cfg.hydraulics
    hyd = hydraulics if hydraulics is not None else make_hydraulic_model(cfg, model)
    return ForceLoop(hyd, force_gain=h.force_gain,
                     deadband_compensation=h.deadband_compensation,
                     friction_scale=h.nominal_friction_scale, kernels=cfg.kernels)
