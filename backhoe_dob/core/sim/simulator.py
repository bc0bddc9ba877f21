"""Offline closed loop: the node graph's objects, chained in the node graph's order.

One step ``k`` (sim time ``t_k = k dt``) is exactly what the ROS graph does in lockstep:

1. plant     ``measure()``      -> joint_states (q_k, v_k, effort = torque of step k-1)
2. observer  ``update(t_k, ...)`` -> disturbance_estimate tau_hat_k
3. controller samples the reference at t_k and ``update(...)`` -> effort_command tau_k
4. plant     ``step(tau_k)``    -> state k+1

The objects come from the factories of :mod:`backhoe_dob.core.build`, which the nodes call
too, so both build identical objects from one :class:`SuiteConfig`.

With ``kernels: compiled`` the loop itself runs in C (:func:`.kernels.run`): the very same
kernel functions the objects call, on the objects' own parameter and state blocks, in the
order above — so it equals calling the objects one by one bit for bit (a test checks), and
:func:`simulate_batch` steps many such loops together.  With ``actuation: hydraulic`` the
step has the inner force loop and the plant on valves in it (:func:`_simulate_hydraulic`
gives the order); it is fused the same way.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from ..build import (make_controller, make_force_loop, make_hydraulic_model,
                     make_hydraulic_plant, make_nominal_model, make_observer, make_plant,
                     make_reference, make_sampler, make_true_model)
from ..config import SuiteConfig
from ..control.controller import ComputedTorqueController
from ..control.observer import DisturbanceObserver
from ..errors import ConfigError, InputError
from ..model import kernels as _kern
from .plant import Measurement, Plant

Array = NDArray[np.float64]


@dataclass
class SimulationResult:
    """Time series of one closed-loop run, one row per step.

    Attributes
    ----------
    t : (N,) sample times [s]; q, v : measured state; q_d, v_d : reference;
    tau : command of each step [N m]; tau_dis : true loading torque (the soil load, plus
    the payload's torque on the dig-swing-dump cycle); tau_dis_hat : estimate;
    force : (N, 3) true bucket load F_L [N]; payload : (N,) mass of the soil in the bucket
    [kg] (0 unless the cycle carries it); wall_seconds : time the loop took;
    hydraulic : with ``actuation: hydraulic``, the actuators' series (name -> (N, ...)):
    ``pressure`` (measured) and ``pressure_true`` (N, 2n: cap, rod per joint) [Pa],
    ``valve`` (commands) and ``spool`` (positions) (N, n), ``tau_applied`` (the true torque
    over the step ending at each sample) and ``tau_measured`` (from the measured pressures,
    what the observer got) [N m]; None otherwise.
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
    payload: Array
    use_dob: bool
    wall_seconds: float = 0.0
    meta: dict = field(default_factory=dict)
    hydraulic: dict | None = None

    @property
    def sim_seconds(self) -> float:
        """Simulated time [s]."""
        return float(len(self.t)) * (self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0


StepHook = Callable[[Measurement, Array, tuple[Array, Array, Array], Array], None]


@dataclass
class _Run:
    """The objects of one closed-loop run, built as the nodes build them."""

    cfg: SuiteConfig
    plant: Plant
    sampler: object
    observer: DisturbanceObserver
    controller: ComputedTorqueController
    steps: int
    #: the inner force loop (``actuation: hydraulic``), else None
    inner: object = None

    @classmethod
    def build(cls, cfg: SuiteConfig, cache: dict | None = None) -> _Run:
        """The run's objects; ``cache`` (a dict) shares models and reference tables between
        runs that would build equal ones (a sweep over gains builds each once)."""
        def cached(key, make):
            if cache is None:
                return make()
            if key not in cache:
                cache[key] = make()
            return cache[key]

        where = (str(cfg.urdf_path), cfg.locked_joints)
        true_model = cached(('true', *where), lambda: make_true_model(cfg))
        nominal = cached(('nominal', *where, tuple(cfg.nominal_mass_scale),
                          tuple(cfg.nominal_inertia_scale)), lambda: make_nominal_model(cfg))
        hydraulic = cfg.actuation == 'hydraulic'
        if hydraulic:  # the actuators, their compiled check and inertia bounds, built once
            hyd_true = cached(('hydraulics', *where, cfg.hydraulics),
                              lambda: make_hydraulic_model(cfg, true_model))
            hyd_nominal = cached(('hydraulics-nominal', *where, tuple(cfg.nominal_mass_scale),
                                  tuple(cfg.nominal_inertia_scale), cfg.hydraulics),
                                 lambda: make_hydraulic_model(cfg, nominal))
        plant = make_hydraulic_plant(cfg, true_model, hyd_true) if hydraulic else make_plant(
            cfg, true_model)
        # the plan depends on the geometry only (IK), never on the inertia scales
        table = cached(('reference', *where, cfg.cycle_times, cfg.cycle_waypoints,
                        cfg.sample_period, cfg.cycle, cfg.swing_dump),
                       lambda: make_reference(cfg, nominal))
        sampler = cached(('sampler', id(table), cfg.kernels), lambda: make_sampler(cfg, table))
        inner = None
        if hydraulic:
            inner = make_force_loop(cfg, nominal, hyd_nominal)
            inner.hyd.check_travel(table.q.min(axis=0), table.q.max(axis=0))
        return cls(cfg, plant, sampler, make_observer(cfg, nominal),
                   make_controller(cfg, nominal), cfg.run_steps,
                   inner)

    @property
    def fusable(self) -> bool:
        """All the objects on the compiled kernels (the MuJoCo plant is not)."""
        return (isinstance(self.plant, Plant) and self.plant.kernels == 'compiled'
                and self.observer.kernels == 'compiled'
                and self.controller.kernels == 'compiled'
                and getattr(self.sampler, 'kernels', '') == 'compiled'
                and (self.inner is None or self.inner.kernels == 'compiled'))

    def loop_dict(self, records: dict[str, Array] | None, sums: Array | None) -> dict:
        """The arguments of :func:`.kernels.run` for this run (its objects' own blocks)."""
        plant, obs, ctrl, smp = self.plant, self.observer, self.controller, self.sampler
        n = plant.model.nv
        d = {'plant_p': plant._P, 'plant_s': plant._S, 'obs_p': obs._P, 'obs_s': obs._S,
             'ctrl_p': ctrl._P, 'knots': smp.t, 'K': smp._Kflat, 'p_first': smp._first,
             'p_last': smp._last, 't_ns': plant.t_ns, 'dt_ns': plant.dt_ns,
             'obs_t_ns': obs._t_ns, 'ref_start_ns': 0, 'sums': sums}
        if self.inner is not None:
            d.update({'hyd_plant_p': plant._H, 'hyd_s': plant._X, 'force_p': self.inner._F,
                      'force_s': self.inner._FS})
        d.update(self.noise(n))
        if records is not None:
            d.update(records)
        return d

    def noise(self, n: int) -> dict[str, Array]:
        """The plant's sensor noise for the whole run, drawn as :meth:`Plant.measure` draws
        it: per step n position then n velocity normals, ``0 + sigma * z``; and the
        pressure transducers' (``pnoise``, from their own generator, 2n per step)."""
        plant, steps = self.plant, self.steps
        out = self._encoder_noise(n)
        sensors = getattr(plant, 'sensors', None)
        pnoise = sensors.draw_run(steps) if sensors is not None else None
        if pnoise is not None:
            out['pnoise'] = pnoise
        return out

    def _encoder_noise(self, n: int) -> dict[str, Array]:
        plant, steps = self.plant, self.steps
        sp, sv = plant.position_noise, plant.velocity_noise
        if sp > 0.0 and sv > 0.0:
            z = plant.rng.standard_normal((steps, 2, n))
            return {'qnoise': np.ascontiguousarray(0.0 + sp * z[:, 0]),
                    'vnoise': np.ascontiguousarray(0.0 + sv * z[:, 1])}
        if sp > 0.0:
            return {'qnoise': 0.0 + sp * plant.rng.standard_normal((steps, n))}
        if sv > 0.0:
            return {'vnoise': 0.0 + sv * plant.rng.standard_normal((steps, n))}
        return {}

    def sync(self, d: dict) -> None:
        """Carry the loop's clocks back to the objects and raise what a step refused."""
        self.plant.t_ns = d['t_ns']
        self.observer._t_ns = d['obs_t_ns']
        self.observer.tau_dis_hat = self.observer._xhat.copy()
        error = d['error']
        if error:
            raise InputError({1: 'observer input is too large to start from; sample dropped',
                              2: 'observer input made the estimate non-finite; sample '
                                 'dropped',
                              3: 'non-finite state, reference or estimate: no command '
                                 'computed',
                              4: 'mass matrix is not positive definite',
                              5: 'observer sample is not after the last one',
                              6: 'reference knots must be finite and strictly increasing',
                              7: 'hydraulic plant state became non-finite (a step too long '
                                 'for the pressure dynamics: raise hydraulics.substeps)',
                              8: 'non-finite state, pressure or torque: no valve command'}.get(
                                  error, f'closed loop stopped (error {error})')
                             + f' (step {d["done"]})')


SERIES = ('t', 'q', 'v', 'q_d', 'v_d', 'tau', 'tau_dis', 'tau_dis_hat', 'force', 'payload')
#: Series with one value per step (the others have one per joint).
_SCALAR = ('t', 'payload')
#: The actuators' series of a hydraulic run (:attr:`SimulationResult.hydraulic`), and how
#: many values per joint each has.
HYD_SERIES = {'pressure': 2, 'pressure_true': 2, 'valve': 1, 'spool': 1, 'tau_applied': 1,
              'tau_measured': 1}


def simulate(cfg: SuiteConfig, *, progress: Callable[[float], None] | None = None,
             on_step: StepHook | None = None, fused: bool = True,
             on_valve: Callable[[int, Array], None] | None = None) -> SimulationResult:
    """Run the dig cycle in one process, no ROS.

    Parameters
    ----------
    cfg : SuiteConfig
    progress : callable, optional
        Called with the fraction done, about 100 times a run.
    on_step : callable, optional
        ``on_step(measurement, tau_dis_hat, (q_d, v_d, a_d), tau)`` after every step's
        command, e.g. to write a bag.  The arrays it is handed are the run's records:
        read them, do not write to them.  (With the fused loop it is called after each
        hundredth of the run for the steps of that part, in order.)
    fused : bool
        With compiled kernels, run the loop in C (default) rather than calling the four
        objects from Python; both give the same numbers bit for bit.
    on_valve : callable, optional
        With ``actuation: hydraulic``: ``on_valve(t_ns, u)``, the valve commands of each step
        (a record: read it only), just before that step's ``on_step`` (``simulate --bag``
        writes them as the controller publishes them).
    """
    run = _Run.build(cfg)
    if fused and run.fusable:
        return _simulate_fused(run, progress, on_step, on_valve)
    return _simulate_objects(run, progress, on_step, on_valve)


def _simulate_objects(run: _Run, progress, on_step, on_valve=None) -> SimulationResult:
    """The loop of the node graph, one object call at a time (any kernels, any engine)."""
    if run.inner is not None:
        return _simulate_hydraulic(run, progress, on_step, on_valve)
    cfg, plant, sampler, observer, controller = (run.cfg, run.plant, run.sampler,
                                                 run.observer, run.controller)
    steps = run.steps
    n = plant.model.nv
    # One list per series, stacked after the loop: appending costs ~50 ns where writing a
    # row of a preallocated array costs ~0.6 µs.  Every array appended is a fresh one (or a
    # constant zero array) that nothing writes to later.
    rec: dict[str, list] = {k: [] for k in SERIES}
    t_l, q_l, v_l, qd_l, vd_l, tau_l, dis_l, hat_l, f_l, pay_l = rec.values()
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
        pay_l.append(meas.payload)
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
    out = _stack(rec, steps, n)
    wall = time.perf_counter() - start  # the stacking is part of the loop's cost
    if progress is not None:
        progress(1.0)
    return SimulationResult(joint_names=tuple(cfg.joint_names), use_dob=cfg.use_dob,
                            wall_seconds=wall, meta={'loop': 'objects',
                                                     'kernels': observer.kernels}, **out)


def _simulate_hydraulic(run: _Run, progress, on_step, on_valve=None) -> SimulationResult:
    """The object loop with hydraulic actuation (docs/hydraulics.md, "The loop"):

    1. plant     ``measure()``      -> q_k, v_k, measured pressures p_k
    2. observer  ``update(t_k, q_k, v_k, (τ_p(k-1) + τ_p(k)) / 2)``: the applied torque from
       the measured pressures (:func:`~..control.hydraulic_control.applied_torque`),
       averaged over the step as the torque acted over it (``ForceLoop.applied``)
    3. controller: the reference at t_k and ``update(...)`` -> τ_d,k (computed torque)
    4. inner loop ``update(q_k, v_k, p_k, τ_d,k, v_d,k)`` -> valve commands u_k
    5. plant     ``step(u_k)``      -> state k+1
    """
    cfg, plant, sampler, observer, controller, inner = (
        run.cfg, run.plant, run.sampler, run.observer, run.controller, run.inner)
    steps = run.steps
    n = plant.model.nv
    rec: dict[str, list] = {k: [] for k in SERIES}
    extra: dict[str, list] = {k: [] for k in HYD_SERIES}
    every = max(1, steps // 100)
    start = time.perf_counter()
    for k in range(steps):
        meas = plant.measure()
        p_true, spool = plant.pressure, plant.spool
        tau_app = inner.applied(meas.q, meas.v, meas.pressure)
        tau_hat = observer.update(meas.t_ns, meas.q, meas.v, tau_app)
        ts = meas.t_ns * 1e-9
        ref = sampler.evaluate(ts)
        tau = controller.update(meas.q, meas.v, ref[0], ref[1], ref[2], tau_hat)
        u = inner.update(meas.q, meas.v, meas.pressure, tau, ref[1], ref[2])
        plant.step(u)
        for key, x in (('t', ts), ('q', meas.q), ('v', meas.v), ('q_d', ref[0]),
                       ('v_d', ref[1]), ('tau', tau), ('tau_dis', meas.tau_dis),
                       ('tau_dis_hat', tau_hat), ('force', meas.force),
                       ('payload', meas.payload)):
            rec[key].append(x)
        for key, x in (('pressure', meas.pressure), ('pressure_true', p_true), ('valve', u),
                       ('spool', spool), ('tau_applied', meas.tau),
                       ('tau_measured', tau_app)):
            extra[key].append(x)
        if on_valve is not None:
            on_valve(meas.t_ns, u)
        if on_step is not None:
            on_step(meas, tau_hat, ref, tau)
        if progress is not None and k % every == 0:
            progress(k / steps)
    out = _stack(rec, steps, n)
    series = {k: np.array(v, dtype=float).reshape(steps, -1) for k, v in extra.items()}
    wall = time.perf_counter() - start
    if progress is not None:
        progress(1.0)
    return SimulationResult(joint_names=tuple(cfg.joint_names), use_dob=cfg.use_dob,
                            wall_seconds=wall, meta={'loop': 'objects',
                                                     'kernels': observer.kernels,
                                                     **_hydraulic_meta(run, steps)},
                            hydraulic=series, **out)


def _stack(rec: dict[str, list], steps: int, n: int) -> dict[str, Array]:
    """The object loops' per-step lists of :data:`SERIES` as the result's arrays."""
    out = {k: np.array(v, dtype=float).reshape(steps, n) for k, v in rec.items()
           if k not in (*_SCALAR, 'force')}
    out['t'] = np.array(rec['t'], dtype=float).reshape(steps)
    out['payload'] = np.array(rec['payload'], dtype=float).reshape(steps)
    out['force'] = np.array(rec['force'], dtype=float).reshape(steps, 3)
    return out


def _records(steps: int, n: int, *, a_d: bool = False, hydraulic: bool = False
             ) -> dict[str, Array]:
    rec = {k: np.empty((steps, n)) for k in SERIES if k not in (*_SCALAR, 'force')}
    rec['t'] = np.empty(steps)
    rec['payload'] = np.empty(steps)
    rec['force'] = np.empty((steps, 3))
    if a_d:
        rec['a_d'] = np.empty((steps, n))
    if hydraulic:
        rec.update({k: np.empty((steps, w * n)) for k, w in HYD_SERIES.items()})
    return rec


def _hydraulic_meta(run: _Run, steps: int) -> dict:
    """``actuation``, and ``substeps``: the mean RK4 substeps per step of the run."""
    if run.inner is None:
        return {}
    return {'actuation': 'hydraulic',
            'substeps': run.plant.substeps_done / steps if steps else 0.0}


def _simulate_fused(run: _Run, progress, on_step, on_valve=None) -> SimulationResult:
    """The same loop in C, in chunks of a hundredth of the run (for progress and hooks)."""
    cfg, plant = run.cfg, run.plant
    steps, n = run.steps, plant.model.nv
    start = time.perf_counter()
    t0_ns = plant.t_ns
    tau0 = plant.tau
    hydraulic = run.inner is not None
    rec = _records(steps, n, a_d=on_step is not None, hydraulic=hydraulic)
    d = run.loop_dict(rec, None)
    sims = [d]
    every = max(1, steps // 100) if (progress or on_step or on_valve) else max(1, steps)
    done = 0
    while done < steps:
        chunk = min(every, steps - done)
        if progress is not None:
            progress(done / steps)
        _kern.run(sims, chunk, done)
        if d['error']:
            run.sync(d)
        if on_step is not None or (on_valve is not None and hydraulic):
            _replay_hook(on_step, rec, done, done + chunk, t0_ns, plant.dt_ns, tau0,
                         on_valve)
        done += chunk
    run.sync(d)
    out = {k: rec[k] for k in SERIES}
    wall = time.perf_counter() - start
    if progress is not None:
        progress(1.0)
    return SimulationResult(joint_names=tuple(cfg.joint_names), use_dob=cfg.use_dob,
                            wall_seconds=wall, meta={'loop': 'fused', 'kernels': 'compiled',
                                                     **_hydraulic_meta(run, steps)},
                            hydraulic={k: rec[k] for k in HYD_SERIES} if hydraulic else None,
                            **out)


def _replay_hook(on_step: StepHook | None, rec: dict[str, Array], lo: int, hi: int,
                 t0_ns: int, dt_ns: int, tau0: Array, on_valve=None) -> None:
    """Call ``on_step`` (and ``on_valve``) for steps lo..hi-1 from the records, as the
    object loop would."""
    hydraulic = 'pressure' in rec
    for k in range(lo, hi):
        if on_valve is not None and hydraulic:
            on_valve(t0_ns + k * dt_ns, rec['valve'][k])
        if on_step is None:
            continue
        if hydraulic:  # the plant's torque is the one the valves gave, not the command
            meas = Measurement(t0_ns + k * dt_ns, rec['q'][k], rec['v'][k],
                               rec['tau_applied'][k], rec['tau_dis'][k], rec['force'][k],
                               float(rec['payload'][k]), rec['pressure'][k])
        else:
            meas = Measurement(t0_ns + k * dt_ns, rec['q'][k], rec['v'][k],
                               rec['tau'][k - 1] if k > 0 else tau0, rec['tau_dis'][k],
                               rec['force'][k], float(rec['payload'][k]))
        on_step(meas, rec['tau_dis_hat'][k], (rec['q_d'][k], rec['v_d'][k], rec['a_d'][k]),
                rec['tau'][k])


@dataclass
class BatchResult:
    """What :func:`simulate_batch` keeps of a run without its time series.

    All per joint, over the run's samples: ``position_rms_rad`` (eq. 15, measured q),
    ``position_rms_true_rad`` (against the true q), ``disturbance_rms_nm`` (eq. 16),
    ``peak_disturbance_nm``, ``torque_rms_nm``, ``torque_peak_nm`` and
    ``saturated_fraction`` (share of steps with the command clipped).
    """

    joint_names: tuple[str, ...]
    steps: int
    position_rms_rad: Array
    position_rms_true_rad: Array
    disturbance_rms_nm: Array
    peak_disturbance_nm: Array
    torque_rms_nm: Array
    torque_peak_nm: Array
    saturated_fraction: Array
    sim_seconds: float
    result: SimulationResult | None = None
    #: this run's share of its group's loop time [s]
    wall_seconds: float = 0.0
    #: the series asked for with ``keep`` (name -> (steps, ...) array), else None
    series: dict[str, Array] | None = None
    #: ``errors='keep'``: why the loop stopped this run early ('' = it ran to the end); the
    #: sums then cover the ``steps_done`` steps before the refusal
    error: str = ''
    steps_done: int = 0


def prepare(cfg: SuiteConfig, cache: dict) -> None:
    """Build into ``cache`` what runs like ``cfg`` share (models, reference table and its
    sampler), as :func:`simulate_batch` would with that cache: a sweep worker does it while
    starting, so its first runs do not pay for it."""
    _Run.build(cfg, cache)


def simulate_batch(cfgs: list[SuiteConfig], *, record: bool = False,
                   progress: Callable[[float], None] | None = None,
                   keep: tuple[str, ...] = (), errors: str = 'raise',
                   cache: dict | None = None) -> list[BatchResult]:
    """Run many closed loops, stepped together in one C loop (compiled kernels only).

    Every configuration gets its own objects (true and nominal models, plant, observer,
    controller, reference); runs of different lengths are grouped by length.  Running sums
    give the metrics without keeping time series; ``record=True`` also keeps each run's
    :class:`SimulationResult` (``BatchResult.result``; memory: 9 series per step).  Each run
    equals :func:`simulate` of its configuration bit for bit.

    Parameters
    ----------
    keep : tuple of str
        Names of :data:`SERIES` (and, of a hydraulic run, :data:`HYD_SERIES`) to keep
        without the others (``BatchResult.series``), e.g. ``('tau_dis', 'tau_dis_hat')``
        for an estimate-lag measure: the loop writes only those records.
    errors : 'raise' or 'keep'
        What a run the loop stopped (a refused state or estimate) does: raise its
        :class:`InputError` (default, as :func:`simulate`), or give its ``BatchResult`` the
        message in ``error`` while the other runs of the batch carry on.
    cache : dict, optional
        Shares models and reference tables with later calls given the same dict (a sweep
        worker keeps one; the caller bounds its size).  Default: shared within this call.
    """
    unknown = sorted(set(keep) - set(SERIES) - set(HYD_SERIES))
    if unknown:
        raise ConfigError(f'keep: unknown series {unknown[0]!r}; known: {", ".join(SERIES)} '
                          f'(and with actuation hydraulic {", ".join(HYD_SERIES)})')
    if errors not in ('raise', 'keep'):
        raise ConfigError(f"errors must be 'raise' or 'keep', got {errors!r}")
    cache = {} if cache is None else cache
    runs = [_Run.build(cfg, cache) for cfg in cfgs]
    for cfg, run in zip(cfgs, runs):
        if not run.fusable:
            raise ConfigError('simulate_batch needs kernels: compiled and engine: pinocchio '
                              f'(got kernels: {cfg.kernels}, engine: {cfg.engine})')
    out: list[BatchResult | None] = [None] * len(runs)
    groups: dict[int, list[int]] = {}
    for i, run in enumerate(runs):
        groups.setdefault(run.steps, []).append(i)
    total = sum(r.steps for r in runs) or 1
    done_total = 0
    for steps, idx in groups.items():
        start = time.perf_counter()
        dicts, recs, sums = [], [], []
        for i in idx:
            n = runs[i].plant.model.nv
            hydraulic = runs[i].inner is not None
            rec = _records(steps, n, hydraulic=hydraulic) if record else None
            if keep and not record:
                rec = {k: v for k, v in _records(steps, n, hydraulic=hydraulic).items()
                       if k in keep}
            s = _kern.block('Sums')
            dicts.append(runs[i].loop_dict(rec, s))
            recs.append(rec)
            sums.append(s)
        every = max(1, steps // 100) if progress else max(1, steps)
        done = 0
        # a run the loop stopped is left out of the later chunks (the C loop would start
        # it again from the state it refused); its steps count is kept here
        active = list(range(len(idx)))
        ran = [0] * len(idx)
        while done < steps and active:
            chunk = min(every, steps - done)
            _kern.run([dicts[j] for j in active], chunk, done)
            for j in active:
                ran[j] += int(dicts[j]['done'])
            active = [j for j in active if not dicts[j]['error']]
            done += chunk
            if progress is not None:
                progress((done_total + done * len(idx)) / total)
        wall = time.perf_counter() - start
        for j, i in enumerate(idx):
            dicts[j]['done'] = ran[j]
            error = ''
            try:
                runs[i].sync(dicts[j])
            except InputError as exc:
                if errors == 'raise':
                    raise
                error = str(exc)
            out[i] = _batch_result(runs[i], sums[j], recs[j], wall / len(idx), record,
                                   error, ran[j])
        done_total += steps * len(idx)
    return out  # type: ignore[return-value]


def _batch_result(run: _Run, s: Array, rec: dict | None, wall: float, record: bool,
                  error: str, done: int) -> BatchResult:
    n = run.plant.model.nv
    f = lambda key: _kern.field(s, 'Sums', key)[:n].copy()  # noqa: E731
    steps = max(1.0, float(_kern.field(s, 'Sums', 'steps')[0]))
    result = None
    if rec is not None and record:
        result = SimulationResult(joint_names=tuple(run.cfg.joint_names),
                                  use_dob=run.cfg.use_dob, wall_seconds=wall,
                                  meta={'loop': 'batch', 'kernels': 'compiled',
                                        **_hydraulic_meta(run, steps)},
                                  hydraulic={k: rec[k] for k in HYD_SERIES}
                                  if run.inner is not None else None,
                                  **{k: rec[k] for k in SERIES})
    series = None if rec is None or record else {k: v[:done] for k, v in rec.items()}
    return BatchResult(wall_seconds=wall, series=series,
                       error=error, steps_done=done,
        joint_names=tuple(run.cfg.joint_names), steps=run.steps,
        position_rms_rad=np.sqrt(f('sq_pos') / steps),
        position_rms_true_rad=np.sqrt(f('sq_pos_true') / steps),
        disturbance_rms_nm=np.sqrt(f('sq_dis') / steps),
        peak_disturbance_nm=f('max_dis'), torque_rms_nm=np.sqrt(f('sq_tau') / steps),
        torque_peak_nm=f('max_tau'), saturated_fraction=f('saturated') / steps,
        sim_seconds=run.steps * run.cfg.dt, result=result)
