"""Offline closed loop: the node graph's objects, chained in the node graph's order.

One step ``k`` (sim time ``t_k = k dt``) is exactly what the ROS graph does in lockstep:

1. plant     ``measure()``      -> joint_states (q_k, v_k, effort = torque of step k-1)
2. observer  ``update(t_k, ...)`` -> disturbance_estimate tau_hat_k
3. controller samples the reference at t_k and ``update(...)`` -> effort_command tau_k
4. plant     ``step(tau_k)``    -> state k+1

The factories below (``make_*``) are what the nodes call too, so both build identical
objects from one :class:`SuiteConfig`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from .config import SuiteConfig
from .controller import ComputedTorqueController
from .errors import ConfigError
from .model import BackhoeModel
from .observer import DisturbanceObserver
from .plant import Measurement, Plant
from .soil import SoilModel
from .trajectory import DigCycle, ReferenceTable

Array = NDArray[np.float64]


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
    """Plant on the true model, reset at the start of the dig cycle."""
    model = model or make_true_model(cfg)
    if cfg.engine != 'pinocchio':
        from .mujoco_plant import MujocoPlant  # optional engine, imported on demand
        plant: Plant = MujocoPlant(cfg, model)
    else:
        plant = Plant(model, SoilModel(cfg.soil), dt=cfg.dt, integrator=cfg.integrator,
                      position_noise=cfg.position_noise, velocity_noise=cfg.velocity_noise,
                      seed=cfg.seed)
    plant.reset(initial_position(cfg, model))
    return plant


def initial_position(cfg: SuiteConfig, model: BackhoeModel) -> Array:
    """Joint angles at the first waypoint (the arm starts at rest there)."""
    q = np.zeros(model.nv)
    q[list(model.planar_indices)] = model.planar_inverse(*cfg.cycle_waypoints[0])
    return q


def make_dig_cycle(cfg: SuiteConfig, model: BackhoeModel | None = None) -> DigCycle:
    """The planned dig cycle of the configuration."""
    return DigCycle(model or make_nominal_model(cfg), cfg.cycle_times, cfg.cycle_waypoints)


def make_reference(cfg: SuiteConfig, model: BackhoeModel | None = None) -> ReferenceTable:
    """The sampled reference the trajectory node publishes."""
    return make_dig_cycle(cfg, model).table(cfg.sample_period)


def make_controller(cfg: SuiteConfig, model: BackhoeModel | None = None
                    ) -> ComputedTorqueController:
    """CTC on the nominal model; limits from the config or the URDF."""
    model = model or make_nominal_model(cfg)
    limit = cfg.torque_limit if cfg.torque_limit is not None else model.effort_limit
    return ComputedTorqueController(model, kp=cfg.kp, kd=cfg.kd, torque_limit=limit,
                                    use_dob=cfg.use_dob)


def make_observer(cfg: SuiteConfig, model: BackhoeModel | None = None) -> DisturbanceObserver:
    """Disturbance observer on the nominal model."""
    return DisturbanceObserver(model or make_nominal_model(cfg), k0=cfg.k0,
                               form=cfg.observer_form)


@dataclass
class SimulationResult:
    """Time series of one closed-loop run, one row per step.

    Attributes
    ----------
    t : (N,) sample times [s]; q, v : measured state; q_d, v_d : reference;
    tau : command of each step [N m]; tau_dis : true loading torque; tau_dis_hat : estimate;
    force : (N, 3) true bucket load F_L [N]; wall_seconds : time the loop took.
    """

    joint_names: tuple[str, ...]
    t: Array
    q: Array
    v: Array
    q_d: Array
    v_d: Array
    tau: Array
    tau_dis: Array
    tau_dis_hat: Array
    force: Array
    use_dob: bool
    wall_seconds: float = 0.0
    meta: dict = field(default_factory=dict)

    @property
    def sim_seconds(self) -> float:
        """Simulated time [s]."""
        return float(len(self.t)) * (self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0


StepHook = Callable[[Measurement, Array, tuple[Array, Array, Array], Array], None]


def simulate(cfg: SuiteConfig, *, progress: Callable[[float], None] | None = None,
             on_step: StepHook | None = None) -> SimulationResult:
    """Run the dig cycle in one process, no ROS.

    Parameters
    ----------
    cfg : SuiteConfig
    progress : callable, optional
        Called with the fraction done, about 100 times a run.
    on_step : callable, optional
        ``on_step(measurement, tau_dis_hat, (q_d, v_d, a_d), tau)`` after every step's
        command, e.g. to write a bag.  The arrays it is handed are the run's records:
        read them, do not write to them.
    """
    true_model = make_true_model(cfg)
    nominal = make_nominal_model(cfg)
    plant = make_plant(cfg, true_model)
    reference = make_reference(cfg, nominal)
    sampler = reference.sampler()
    observer = make_observer(cfg, nominal)
    controller = make_controller(cfg, nominal)
    steps = int(round(cfg.run_duration / cfg.dt))
    n = true_model.nv
    # One list per series, stacked after the loop: appending costs ~50 ns where writing a
    # row of a preallocated array costs ~0.6 µs.  Every array appended is a fresh one (or a
    # constant zero array) that nothing writes to later.
    rec: dict[str, list] = {k: [] for k in ('t', 'q', 'v', 'q_d', 'v_d', 'tau', 'tau_dis',
                                             'tau_dis_hat', 'force')}
    t_l, q_l, v_l, qd_l, vd_l, tau_l, dis_l, hat_l, f_l = rec.values()
    measure, observe, evaluate = plant.measure, observer.update, sampler.evaluate
    command, step = controller.update, plant.step
    every = max(1, steps // 100)
    start = time.perf_counter()
    for k in range(steps):
        meas = measure()
        tau_hat = observe(meas.t_ns, meas.q, meas.v, meas.tau)
        ts = meas.t_ns * 1e-9
        ref = evaluate(ts)
        tau = command(meas.q, meas.v, ref[0], ref[1], ref[2], tau_hat)
        step(tau)
        t_l.append(ts)
        q_l.append(meas.q)
        v_l.append(meas.v)
        qd_l.append(ref[0])
        vd_l.append(ref[1])
        tau_l.append(tau)
        dis_l.append(meas.tau_dis)
        hat_l.append(tau_hat)
        f_l.append(meas.force)
        if on_step is not None:
            on_step(meas, tau_hat, ref, tau)
        if progress is not None and k % every == 0:
            progress(k / steps)
    out = {k: np.array(v, dtype=float).reshape(steps, n) for k, v in rec.items()
           if k not in ('t', 'force')}
    out['t'] = np.array(t_l, dtype=float).reshape(steps)
    out['force'] = np.array(f_l, dtype=float).reshape(steps, 3)
    wall = time.perf_counter() - start  # the stacking is part of the loop's cost
    if progress is not None:
        progress(1.0)
    return SimulationResult(joint_names=tuple(cfg.joint_names), use_dob=cfg.use_dob,
                            wall_seconds=wall, **out)
