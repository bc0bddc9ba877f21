"""Turn a recorded bag into the time series the metrics and plots take (ROS-free).

From ``joint_states`` (measured q), ``reference_trajectory`` (sampled at each state's stamp
with the same interpolation the controller uses, so q_d is exactly what was commanded
against), ``disturbance_estimate`` and ``disturbance_true``, aligned by header stamp.
States repeated by the lockstep keep-alive are counted once.  A dig-swing-dump bag also
gives the payload readings and truth (``payload_estimate``, ``_std``, ``payload_true``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .bag.reader import open_bag
from .bag.schemas import BagError
from .core.trajectory import ReferenceTable
from .topics import ANALYSIS_TOPICS, PAYLOAD_TOPICS, bare

Array = NDArray[np.float64]


@dataclass
class RunSeries:
    """Aligned samples of one recorded run (one row per joint_states stamp)."""

    joint_names: tuple[str, ...]
    t: Array
    q: Array
    v: Array
    q_d: Array
    tau: Array
    tau_dis: Array
    tau_dis_hat: Array
    report: str = ''
    meta: dict = field(default_factory=dict)
    #: ``{topic: (stamps [ns], masses [kg])}`` of the payload topics, when recorded
    payload: dict = field(default_factory=dict)

    @property
    def sim_seconds(self) -> float:
        return float(self.t[-1] - self.t[0] + (self.t[1] - self.t[0])) if len(self.t) > 1 \
            else 0.0

    def as_series(self) -> dict:
        return {'t': self.t, 'q': self.q, 'q_d': self.q_d, 'tau_dis': self.tau_dis,
                'tau_dis_hat': self.tau_dis_hat}


def _by_stamp(arrays) -> tuple[NDArray[np.int64], NDArray[np.intp]]:
    """Unique stamps (sorted) and the index of the first message with each."""
    stamps, first = np.unique(arrays.stamp_ns, return_index=True)
    return stamps, first


def _reference(bag) -> tuple[ReferenceTable, int]:
    """The last reference_trajectory of the bag as a table, and its start stamp [ns]."""
    last = None
    for _topic, msgtype, _log, data in bag.messages('reference_trajectory'):
        last = (msgtype, data)
    d = bag.decode(*last)
    try:
        pts = d['points']
        if len(pts) < 2:
            raise BagError('reference_trajectory has fewer than two points')
        t = np.array([p['time_from_start']['sec'] * 1_000_000_000
                      + p['time_from_start']['nanosec'] for p in pts], dtype=np.int64)
        stamp = d['header']['stamp']
        start = stamp['sec'] * 1_000_000_000 + stamp['nanosec']
        table = ReferenceTable(
            t_ns=t, q=np.array([p['positions'] for p in pts], dtype=float),
            v=np.array([p['velocities'] for p in pts], dtype=float),
            a=np.array([p['accelerations'] for p in pts], dtype=float),
            joint_names=tuple(d['joint_names']))
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - any inconsistency (or another schema) is a bad bag
        raise BagError(f'reference_trajectory is unusable: {type(exc).__name__}: {exc}'
                       ) from None
    return table, start


def _masses(bag, topic: str) -> tuple[NDArray[np.int64], Array]:
    """Stamps (unique, sorted) and ``inertia.m`` of an InertiaStamped topic."""
    out: dict[int, float] = {}
    for _topic, msgtype, _log, data in bag.messages(topic):
        d = bag.decode(msgtype, data)
        try:
            stamp = d['header']['stamp']
            out.setdefault(stamp['sec'] * 1_000_000_000 + stamp['nanosec'],
                           float(d['inertia']['m']))
        except (KeyError, TypeError):
            raise BagError(f'{topic} is not a geometry_msgs/InertiaStamped') from None
    t = np.array(sorted(out), dtype=np.int64)
    return t, np.array([out[k] for k in t.tolist()], dtype=float)


def load_run(path: str | Path) -> RunSeries:
    """Read a bag (directory or bare .mcap, complete or truncated) into aligned arrays.

    Raises
    ------
    BagError
        Unreadable bag, or one without the topics the analysis needs.
    """
    bag = open_bag(path)
    try:
        present = {bare(name): info.message_count for name, info in bag.topics().items()}
        missing = [t for t in ANALYSIS_TOPICS if not present.get(t)]
        if missing:
            raise BagError(f'{path}: no {", ".join(missing)} messages (not a backhoe_dob '
                           'run, or recorded without them)')
        table, start = _reference(bag)
        names = table.joint_names
        series = {}
        for topic in ('joint_states', 'disturbance_estimate', 'disturbance_true'):
            arrays = bag.joint_states(topic)
            if tuple(arrays.names) != tuple(names):
                perm = [list(arrays.names).index(j) for j in names] \
                    if sorted(arrays.names) == sorted(names) else None
                if perm is None:
                    raise BagError(f'{topic} names joints {list(arrays.names)}, the '
                                   f'reference {list(names)}')
            else:
                perm = slice(None)
            stamps, first = _by_stamp(arrays)
            series[topic] = (stamps, first, arrays, perm)
        payload = {t: _masses(bag, t) for t in PAYLOAD_TOPICS if present.get(t)}
        report = bag.report
        info = (bag.metadata or {}).get('rosbag2_bagfile_information', bag.metadata or {})
        custom = dict(info.get('custom_data') or {}) if isinstance(info, dict) else {}
    finally:
        bag.close()
    common = series['joint_states'][0]
    for topic in ('disturbance_estimate', 'disturbance_true'):
        common = np.intersect1d(common, series[topic][0], assume_unique=True)
    if len(common) < 2:
        raise BagError(f'{path}: fewer than two states with both an estimate and the true '
                       'disturbance')

    def take(topic, field):
        stamps, first, arrays, perm = series[topic]
        rows = first[np.searchsorted(stamps, common)]
        return getattr(arrays, field)[rows][:, perm]

    q, v, tau = (take('joint_states', f) for f in ('position', 'velocity', 'effort'))
    hat = take('disturbance_estimate', 'effort')
    dis = take('disturbance_true', 'effort')
    sampler = table.sampler()
    q_d = sampler.evaluate_many((common - start) * 1e-9)[0]
    stamps = common
    t = np.array(stamps, dtype=float) * 1e-9
    return RunSeries(joint_names=names, t=t, q=q, v=v, q_d=q_d, tau=tau, tau_dis=dis,
                     tau_dis_hat=hat, payload=payload, report=report.message if report else '',
                     meta={'states': len(series['joint_states'][0]), 'aligned': len(common),
                           'truncated': bool(report and report.truncated), 'custom': custom})


def payload_cycles(series: RunSeries) -> list[dict]:
    """Per loaded swing of a dig-swing-dump bag: estimated vs true payload (see
    :func:`backhoe_dob.core.payload.cycles_from_readings`); [] without payload topics."""
    from .core.payload import cycles_from_readings

    p = series.payload
    if 'payload_estimate' not in p or 'payload_true' not in p:
        return []
    t, mass = p['payload_estimate']
    ts, std = p.get('payload_estimate_std', (t, np.full(len(t), np.nan)))
    std = std[np.searchsorted(ts, t)] if len(ts) == len(t) and np.array_equal(ts, t) else \
        np.interp(t, ts, std) if len(ts) else np.full(len(t), np.nan)
    return cycles_from_readings(t, mass, std, *p['payload_true'])
