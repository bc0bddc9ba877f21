"""``simulate --bag``: an offline run written with the topics and layout of a ROS run.

The messages carry what the nodes would publish at each step (the same stamps, the same
values), so ``backhoe-dob analyze`` and any bag tool treat both alike.  Log time is the wall
clock at the start of the run plus sim time.
"""
from __future__ import annotations

import time
from pathlib import Path

from .core.config import SuiteConfig
from .core.control.joint_trajectory import wire_start
from .core.control.payload import make_payload_estimator, payload_frame, weight_message
from .core.sim.simulator import SimulationResult, simulate
from .core.build import make_nominal_model, make_reference
from .core.model.wrench import tip_force_from_torque
from .core.errors import ConfigError
from .topics import HYDRAULIC_TOPICS, PAYLOAD_TOPICS, TOPIC_BY_NAME, bare, chamber_names
from .bag.cdr import encode_clock, encode_joint_state, encode_wrench_stamped
from .bag.options import bag_options, hydraulic_labels
from .bag.writer import BagWriter

FRAME = 'base_link'
OFFLINE_TOPICS = ('joint_states', 'effort_command', 'reference_trajectory',
                  'disturbance_estimate', 'disturbance_true', 'bucket_wrench_estimate',
                  'bucket_wrench_true', 'clock')


def _stamp(ns: int) -> dict:
    return {'sec': ns // 1_000_000_000, 'nanosec': ns % 1_000_000_000}


def _qos(name: str) -> dict:
    """What a recording of the node suite shows for the topic's publisher: reliability and
    durability as the nodes offer them, history and depth as discovery reports them
    (unknown, 0: DDS does not announce a writer's history)."""
    reliability, durability, _depth = TOPIC_BY_NAME[name].qos
    return {'history': 'unknown', 'depth': 0, 'reliability': reliability,
            'durability': durability}


def reference_message(cfg: SuiteConfig) -> dict:
    """The trajectory node's JointTrajectory as a dict (starting at t = 0: ``wire_start``)."""
    table = make_reference(cfg)
    stamp, shift = wire_start(0)
    return {
        'header': {'stamp': _stamp(stamp), 'frame_id': 'base_link'},
        'joint_names': list(table.joint_names),
        'points': [{'positions': table.q[i], 'velocities': table.v[i],
                    'accelerations': table.a[i], 'time_from_start': _stamp(int(t))}
                   for i, t in enumerate((table.t_ns + shift).tolist())],
    }


def simulate_to_bag(cfg: SuiteConfig, path: str | Path, *, progress=None) -> SimulationResult:
    """Run :func:`simulate` and record it as a bag in ``path`` (a new directory), with the
    recorder's settings of ``cfg`` (:func:`~.bag.options.bag_options`; ``record_topics``,
    if not empty, chooses among the topics an offline run has)."""
    names = list(cfg.joint_names)
    model = make_nominal_model(cfg)
    base = time.time_ns()
    labels = {'source': 'backhoe-dob simulate', 'preset': cfg.preset, 'mode': 'offline',
              'engine': cfg.engine, 'use_dob': 'true' if cfg.use_dob else 'false',
              'cycle': cfg.cycle, **hydraulic_labels(cfg.values)}
    # the dig-swing-dump cycle's payload, weighed as the observer node weighs it
    estimator = make_payload_estimator(cfg, model)
    hydraulic = cfg.actuation == 'hydraulic'
    topics = OFFLINE_TOPICS + (PAYLOAD_TOPICS if estimator is not None else ()) + (
        HYDRAULIC_TOPICS if hydraulic else ())
    chambers = chamber_names(names)
    wanted = [bare(name) for name in cfg.values['record_topics']]
    if wanted:
        missing = sorted(set(wanted) - set(topics))
        if missing:
            raise ConfigError(f'record_topics: an offline run has no topic {missing[0]!r} '
                              f'(it has {", ".join(topics)})')
        topics = tuple(name for name in topics if name in wanted)
    if estimator is not None:
        frame, com = payload_frame(model), cfg.payload.com
        unit = cfg.payload.unit_inertia()
        period = max(1, int(round(cfg.payload.publish_period * 1e9)))
    with BagWriter(path, custom_data=labels, **bag_options(cfg.values)) as bag:
        for name in topics:
            bag.add_topic('/' + name, TOPIC_BY_NAME[name].msgtype, qos=_qos(name))
        keep = {'/' + name for name in topics}

        def w(topic: str, data, log: int) -> None:
            if topic in keep:
                bag.write(topic, data, log)

        def message(topic: str, msg: dict, log: int) -> None:
            if topic in keep:
                bag.write_message(topic, msg, log)

        message('/reference_trajectory', reference_message(cfg), base)

        def inertia(t: int, m: float) -> dict:
            return {'header': {'stamp': _stamp(t), 'frame_id': frame},
                    'inertia': {'m': m, 'com': dict(zip('xyz', com)),
                                'ixx': m * unit[0, 0], 'iyy': m * unit[1, 1],
                                'izz': m * unit[2, 2]}}

        def on_payload(meas, tau_hat, log: int) -> None:
            t = meas.t_ns
            if t % period == 0:
                message('/payload_true', inertia(t, meas.payload), log)
            got = estimator.update(t, meas.q, meas.v, tau_hat)
            if got is not None:
                message('/payload_estimate', inertia(t, got.mass), log)
                message('/payload_estimate_std', inertia(t, got.std), log)
            if got is not None and got.final:
                e = estimator
                message('/payload_weight', weight_message(
                    e.weighings[-1], e.tare, e.tare_model, e.tare_coefficients, frame), log)

        valve = {}  # the step's valve commands (on_valve comes just before on_step)

        def on_valve(t_ns: int, u) -> None:
            valve['u'] = u

        def on_step(meas, tau_hat, ref, tau) -> None:
            t = meas.t_ns
            log = base + t
            if estimator is not None:
                on_payload(meas, tau_hat, log)
            if hydraulic:  # as the plant and the controller publish them
                w('/chamber_pressures', encode_joint_state(t, chambers, effort=meas.pressure),
                  log)
            w('/disturbance_true', encode_joint_state(t, names, effort=meas.tau_dis), log)
            w('/bucket_wrench_true', encode_wrench_stamped(t, meas.force, frame_id=FRAME), log)
            w('/clock', encode_clock(t), log)
            w('/joint_states', encode_joint_state(t, names, meas.q, meas.v, meas.tau), log)
            w('/disturbance_estimate', encode_joint_state(t, names, effort=tau_hat), log)
            w('/bucket_wrench_estimate', encode_wrench_stamped(
                t, tip_force_from_torque(model, meas.q, tau_hat), frame_id=FRAME), log)
            if hydraulic:
                w('/valve_command', encode_joint_state(t, names, valve['u']), log)
            w('/effort_command', encode_joint_state(t, names, effort=tau), log)

        return simulate(cfg, progress=progress, on_step=on_step,
                        on_valve=on_valve if hydraulic else None)
