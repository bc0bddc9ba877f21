"""Turn a recorded bag into the time series the metrics and plots take (ROS-free).

From ``joint_states`` (measured q), ``reference_trajectory`` (every plan of the bag; each
state is compared with the plan in force at its stamp, sampled with the controller's
interpolation), ``disturbance_estimate`` and ``disturbance_true``, aligned by header stamp.
States repeated by the lockstep keep-alive are counted once (the first message of a stamp).
A dig-swing-dump bag also gives the payload readings, the buckets weighed and the truth
(``payload_estimate``, ``payload_estimate_std``, ``payload_weight``, ``payload_true``:
:func:`payload_cycles`).

The bag is read batch by batch (a few tens of MB of chunks at a time): the metrics of
eqs. (15)-(16) accumulate as the batches pass, so :func:`analyze_bag` needs memory for one
batch and the stamps seen so far, not for the run; :func:`load_run` keeps the aligned series
too (for plots and CSV).

Plans.  ``reference_trajectory`` may carry many plans (the dig cycle once; a teleop session
a segment every 20 ms).  The plan in force at stamp t is the one with the latest
``header.stamp`` <= t (of plans with equal stamps, the one received last), evaluated at
``t - header.stamp`` and holding its first and last point outside its knots, as the
controller does (a plan stamped −1 ns is one that starts at t = 0, written so because a
zero stamp means "now": :func:`~.core.control.joint_trajectory.from_wire`).  The
controller's splice of a new plan onto the running one (its lead-in from the running
sample) is not replayed: a plan rules from its stamp as its own values say.  A plan the controller would reject (joints that do not match, fewer than
two points, times not increasing, non-finite values) is skipped, so the previous one stays
in force.  States before the first plan's stamp have no reference: they are left out of the
metrics and the report says how many.  The controller switches when a plan *arrives*, not at
its stamp; on a recording the two differ by the plan's transport delay (a few steps), during
which both plans start from the same state.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .bag.cdr import decode_joint_state
from .bag.reader import open_bag
from .bag.schemas import BagError
from .core.errors import BackhoeError
from .core.metrics import RunMetrics
from .core.control.joint_trajectory import from_wire
from .core.control.trajectory import ReferenceTable, quintic_coefficients
from .topics import ANALYSIS_TOPICS, PAYLOAD_TOPICS, bare

Array = NDArray[np.float64]
STATE_TOPICS = ('joint_states', 'disturbance_estimate', 'disturbance_true')


@dataclass
class RunSeries:
    """Aligned samples of one recorded run (one row per joint_states stamp with a plan)."""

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
    #: ``{topic: (stamps [ns], masses [kg])}`` of the payload topics, when recorded;
    #: ``payload_weight``: the buckets weighed, rows of ``read_weight``
    payload: dict = field(default_factory=dict)

    @property
    def sim_seconds(self) -> float:
        return _sim_seconds(self.t)

    def as_series(self) -> dict:
        return {'t': self.t, 'q': self.q, 'q_d': self.q_d, 'tau_dis': self.tau_dis,
                'tau_dis_hat': self.tau_dis_hat}


def _sim_seconds(t: Array) -> float:
    """The sim time the states ``t`` cover: first to last, plus one period, the smallest
    interval between them (a realtime bag holds the last state of each tick, so its first
    interval can be a stall of the start: 0.86 s once, which counted twice)."""
    if len(t) < 2:
        return 0.0
    steps = np.diff(np.unique(t))
    return float(t[-1] - t[0] + (steps.min() if steps.size else 0.0))


@dataclass
class RunAnalysis:
    """What :func:`analyze_bag` found: the metrics, counts, and the series if kept."""

    metrics: RunMetrics
    samples: int
    sim_seconds: float
    report: str
    meta: dict
    series: RunSeries | None = None
    #: as :attr:`RunSeries.payload`
    payload: dict = field(default_factory=dict)

    @property
    def notes(self) -> list[str]:
        """Sentences for the user about what was left out (empty if nothing was)."""
        return list(self.meta.get('notes', []))


# -- plans ---------------------------------------------------------------------------------

class Plans:
    """Every usable ``reference_trajectory`` of a bag, and the plan in force at each stamp.

    Parameters
    ----------
    joint_names
        Column order of the samples; each plan is mapped to it by name.
    plans
        ``(header stamp [ns], ReferenceTable)`` in the order received.

    Notes
    -----
    Sampling is vectorized over samples *and* plans: every plan's knots lie on one int64
    axis (plan k shifted past plan k-1), one ``searchsorted`` finds each sample's segment,
    and the quintic coefficients (the controller's :func:`quintic_coefficients`) are worked
    out only for the segments some sample falls in.  A teleop hour (a plan every 20 ms) is
    sampled as fast as the one-plan dig cycle.
    """

    def __init__(self, joint_names: tuple[str, ...],
                 plans: list[tuple[int, ReferenceTable]]) -> None:
        self.joint_names = joint_names
        order = sorted(range(len(plans)), key=lambda i: plans[i][0])  # stable: equal stamps
        self.count = len(plans)                                    # keep the arrival order
        starts = [plans[i][0] for i in order]
        tables = [plans[i][1] for i in order]
        self.starts = np.array(starts, np.int64)
        n_knots = np.array([len(t.t_ns) for t in tables], np.int64)
        self.first = np.cumsum(np.concatenate(([0], n_knots[:-1])))   # first knot of plan
        self.last = self.first + n_knots - 1
        knots = np.concatenate([t.t_ns for t in tables]) if tables else np.empty(0, np.int64)
        self.knot_ns = knots
        spans = knots[self.last] - knots[self.first] if tables else np.empty(0, np.int64)
        shift = np.concatenate(([0], np.cumsum(spans + 1)[:-1])) - knots[self.first] \
            if tables else np.empty(0, np.int64)
        self.shift = shift
        self.axis = knots + np.repeat(shift, n_knots)    # all knots, increasing
        self.q = np.concatenate([t.q for t in tables]) if tables else np.empty((0, 0))
        self.v = np.concatenate([t.v for t in tables]) if tables else np.empty((0, 0))
        self.a = np.concatenate([t.a for t in tables]) if tables else np.empty((0, 0))

    def sample(self, stamps: NDArray[np.int64]) -> tuple[Array, NDArray[np.bool_]]:
        """q_d at each stamp, and which stamps a plan covers (the others get NaN)."""
        n, d = stamps.shape[0], len(self.joint_names)
        out = np.full((n, d), np.nan)
        plan = np.searchsorted(self.starts, stamps, side='right') - 1
        covered = plan >= 0
        if not covered.any():
            return out, covered
        idx = np.flatnonzero(covered)
        p = plan[idx]
        local = stamps[idx] - self.starts[p]          # ns since the plan's stamp
        lo, hi = self.knot_ns[self.first[p]], self.knot_ns[self.last[p]]
        before, after = local <= lo, local >= hi
        out[idx[before]] = self.q[self.first[p[before]]]
        out[idx[after]] = self.q[self.last[p[after]]]
        inside = ~(before | after)
        if inside.any():
            j, p_in, t_in = idx[inside], p[inside], local[inside]
            seg = np.searchsorted(self.axis, t_in + self.shift[p_in], side='right') - 1
            used, which = np.unique(seg, return_inverse=True)
            t0 = self.knot_ns[used].astype(float) * 1e-9
            T = (self.knot_ns[used + 1].astype(float) * 1e-9 - t0)[:, None]
            c = quintic_coefficients(self.q[used], self.v[used], self.a[used], self.q[used + 1],
                                     self.v[used + 1], self.a[used + 1], T)[:, which]
            s = (t_in.astype(float) * 1e-9 - t0[which])[:, None]   # as the controller does
            out[j] = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        return out, covered


def _plan_table(msg: Any, names: tuple[str, ...] | None) -> tuple[int, ReferenceTable]:
    """A decoded JointTrajectory as (stamp, table in ``names`` order); ConfigError or
    BagError if the controller would refuse it."""
    try:
        joints = tuple(str(j) for j in msg.joint_names)
        order = joints if names is None else names
        if sorted(joints) != sorted(order) or len(set(joints)) != len(joints):
            raise BagError(f'plan joints {list(joints)} are not {list(order)}')
        perm = [joints.index(j) for j in order]
        pts = msg.points
        t = np.array([p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
                      for p in pts], np.int64)
        arrays = []
        for key in ('positions', 'velocities', 'accelerations'):
            rows = [np.asarray(getattr(p, key), float) for p in pts]
            if any(r.shape != (len(joints),) for r in rows):
                raise BagError(f'a plan point lacks {len(joints)} {key}')
            arrays.append(np.array(rows).reshape(len(pts), len(joints))[:, perm])
        stamp = msg.header.stamp
        start, t = from_wire(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), t)
        return start, ReferenceTable(t_ns=t, q=arrays[0], v=arrays[1], a=arrays[2],
                                     joint_names=tuple(order))
    except BackhoeError:
        raise
    except (AttributeError, TypeError, ValueError) as exc:
        raise BagError(f'unusable plan: {type(exc).__name__}: {exc}') from None


def read_plans(bag: Any, names: tuple[str, ...] | None = None) -> tuple[Plans, int]:
    """Every reference_trajectory of ``bag`` as :class:`Plans` with columns in ``names``
    order (default: the first plan's), and how many were skipped (those the controller
    rejects).

    Raises
    ------
    BagError
        If no plan is usable.
    """
    plans: list[tuple[int, ReferenceTable]] = []
    skipped = 0
    reason = ''
    for _topic, msgtype, _log, data in bag.messages('reference_trajectory'):
        try:
            start, table = _plan_table(bag.decode(msgtype, data), names)
        except BackhoeError as exc:
            skipped += 1
            reason = reason or str(exc)
            continue
        names = table.joint_names
        plans.append((start, table))
    if not plans:
        raise BagError(f'reference_trajectory holds no usable plan ({skipped} rejected'
                       f'{": " + reason if reason else ""})')
    return Plans(names, plans), skipped


# -- states --------------------------------------------------------------------------------

def _perm(names: tuple[str, ...], order: tuple[str, ...], topic: str) -> list[int] | slice:
    if names == order:
        return slice(None)
    if sorted(names) != sorted(order):
        raise BagError(f'{topic} names joints {list(names)}, the reference {list(order)}')
    return [list(names).index(j) for j in order]


class _Aligner:
    """Pairs, batch by batch, the first message of each stamp on the three state topics.

    Equivalent to taking each topic's first message per stamp over the whole bag and
    intersecting the stamps, but holds only the stamps seen so far (8 bytes each per topic)
    and the rows still waiting for a partner.
    """

    FIELDS = {'joint_states': ('position', 'velocity', 'effort'),
              'disturbance_estimate': ('effort',), 'disturbance_true': ('effort',)}

    def __init__(self, names: dict[str, str], order: tuple[str, ...]) -> None:
        self.names = names                      # bare topic -> topic name in the bag
        self.order = order
        self.perm: dict[str, list[int] | slice | None] = {t: None for t in names}
        self.seen = {t: np.empty(0, np.int64) for t in names}
        self.wait: dict[str, dict[str, NDArray[Any]]] = {t: {} for t in names}
        self.states = 0                         # distinct joint_states stamps

    def add(self, batch: dict[str, Any]) -> dict[str, NDArray[Any]] | None:
        """Take one batch; return the rows that are now complete (or None)."""
        for topic, name in self.names.items():
            arrays = batch[name]
            if not len(arrays):
                continue
            if self.perm[topic] is None:
                self.perm[topic] = _perm(tuple(arrays.names), self.order, name)
            stamps, first = np.unique(arrays.stamp_ns, return_index=True)
            seen = self.seen[topic]
            if seen.shape[0] and stamps[0] <= seen[-1]:
                at = np.minimum(np.searchsorted(seen, stamps), seen.shape[0] - 1)
                new = seen[at] != stamps
                stamps, first = stamps[new], first[new]
                self.seen[topic] = np.sort(np.concatenate([seen, stamps]), kind='stable')
            else:
                self.seen[topic] = np.concatenate([seen, stamps])
            if topic == 'joint_states':
                self.states += stamps.shape[0]
            rows = {'stamp': stamps}
            for f in self.FIELDS[topic]:
                rows[f] = getattr(arrays, f)[first][:, self.perm[topic]]
            waiting = self.wait[topic]
            self.wait[topic] = {k: np.concatenate([waiting[k], v]) if waiting else v
                                for k, v in rows.items()}
        return self._complete()

    def _complete(self) -> dict[str, NDArray[Any]] | None:
        waits = [self.wait[t] for t in self.names]
        if not all(waits):
            return None
        common = waits[0]['stamp']
        for w in waits[1:]:
            common = np.intersect1d(common, w['stamp'], assume_unique=True)
        if not common.shape[0]:
            return None
        out: dict[str, NDArray[Any]] = {'stamp': common}
        for topic in self.names:
            w = self.wait[topic]
            keep = ~np.isin(w['stamp'], common, assume_unique=True)
            take = np.searchsorted(w['stamp'], common, sorter=np.argsort(w['stamp']))
            where = np.argsort(w['stamp'])[take]
            for f in self.FIELDS[topic]:
                out[(topic, f)] = w[f][where]
            self.wait[topic] = {k: v[keep] for k, v in w.items()}
        return out

    def unmatched(self) -> dict[str, int]:
        return {t: int(self.wait[t]['stamp'].shape[0]) if self.wait[t] else 0
                for t in self.names}


class _Totals:
    """Eqs. (15)-(16) accumulated block by block."""

    def __init__(self, d: int) -> None:
        self.n = 0
        self.sq_q = np.zeros(d)
        self.sq_tau = np.zeros(d)
        self.peak = np.zeros(d)
        self.t_min: int | None = None           # the smallest stamp, and the largest
        self.t_max: int | None = None
        self.step: int | None = None            # the smallest interval seen (a period)

    def add(self, stamps, q, q_d, dis, hat) -> None:
        if not stamps.shape[0]:
            return
        self.n += stamps.shape[0]
        e = q_d - q
        self.sq_q += np.einsum('ij,ij->j', e, e)
        e = dis - hat
        self.sq_tau += np.einsum('ij,ij->j', e, e)
        self.peak = np.maximum(self.peak, np.abs(dis).max(axis=0))
        # the period from within each block and across its seam with what came before
        seen = np.unique(stamps if self.t_max is None else np.r_[stamps, self.t_min,
                                                                  self.t_max])
        if seen.size > 1:
            step = int(np.diff(seen).min())
            self.step = step if self.step is None else min(self.step, step)
        low, top = int(stamps.min()), int(stamps.max())
        self.t_min = low if self.t_min is None else min(self.t_min, low)
        self.t_max = top if self.t_max is None else max(self.t_max, top)

    def metrics(self, joints: tuple[str, ...]) -> RunMetrics:
        return RunMetrics(joints=joints, position_rms_rad=np.sqrt(self.sq_q / self.n),
                          disturbance_rms_nm=np.sqrt(self.sq_tau / self.n),
                          peak_disturbance_nm=self.peak)

    def sim_seconds(self) -> float:
        if self.n < 2:
            return 0.0
        return (self.t_max - self.t_min + (self.step or 0)) * 1e-9


def analyze_bag(path: str | Path, *, keep_series: bool = False,
                batch_bytes: int = 64 << 20) -> RunAnalysis:
    """Table 3 errors of a recorded run, streamed through the bag.

    Parameters
    ----------
    path
        A bag (directory of one or more files, with or without metadata.yaml, a .db3 bag,
        or a bare .mcap; complete or truncated).
    keep_series
        Also return the aligned series (memory for the whole run).
    batch_bytes
        About this much of the bag's records is decoded at a time.

    Raises
    ------
    BagError
        Unreadable bag, or one without the topics the analysis needs.
    """
    bag = open_bag(path)
    try:
        topics = bag.topics()
        present = {bare(name): info.message_count for name, info in topics.items()}
        missing = [t for t in ANALYSIS_TOPICS if not present.get(t)]
        if missing:
            raise BagError(f'{path}: no {", ".join(missing)} messages (not a backhoe_dob '
                           'run, or recorded without them)')
        states = next(iter(bag.messages('joint_states')), None)
        order = decode_joint_state(states[3]).names if states else None
        plans, rejected = read_plans(bag, order)
        names = plans.joint_names
        resolved = {t: next(n for n in topics if bare(n) == t) for t in STATE_TOPICS}
        aligner = _Aligner(resolved, names)
        totals = _Totals(len(names))
        blocks: list[dict[str, NDArray[Any]]] = []
        uncovered = 0
        for batch in bag.joint_state_batches(list(resolved.values()), batch_bytes):
            rows = aligner.add(batch)
            if rows is None:
                continue
            q_d, covered = plans.sample(rows['stamp'])
            if not covered.all():
                uncovered += int((~covered).sum())
                rows = {k: v[covered] for k, v in rows.items()}
                q_d = q_d[covered]
            rows['q_d'] = q_d
            totals.add(rows['stamp'], rows[('joint_states', 'position')], q_d,
                       rows[('disturbance_true', 'effort')],
                       rows[('disturbance_estimate', 'effort')])
            if keep_series:
                blocks.append(rows)
        payload = {t: (_weights if t == 'payload_weight' else _masses)(bag, t)
                   for t in PAYLOAD_TOPICS if present.get(t)}
        report = bag.report
        info = bag.metadata or {}
        custom = dict(info.get('custom_data') or {}) if isinstance(info, dict) else {}
    finally:
        bag.close()
    if totals.n < 2:
        raise BagError(f'{path}: fewer than two states with both an estimate and the true '
                       'disturbance' + (f' under a plan ({uncovered} came before the first '
                                        'reference_trajectory)' if uncovered else ''))
    notes = []
    if uncovered:
        notes.append(f'{uncovered} states before the first reference_trajectory have no plan '
                     'and were left out')
    if rejected:
        notes.append(f'{rejected} reference_trajectory messages the controller would reject '
                     'were skipped')
    unmatched = aligner.unmatched()
    meta = {'states': aligner.states, 'aligned': totals.n, 'plans': plans.count,
            'plans_rejected': rejected, 'uncovered': uncovered, 'unmatched': unmatched,
            'truncated': bool(report and report.truncated), 'custom': custom, 'notes': notes}
    series = _series(blocks, names, report.message, meta) if keep_series else None
    if series is not None:
        series.payload = payload
    return RunAnalysis(totals.metrics(names), totals.n, totals.sim_seconds(),
                       report.message if report else '', meta, series, payload)


def _series(blocks: list[dict[str, NDArray[Any]]], names: tuple[str, ...], report: str,
            meta: dict) -> RunSeries:
    def cat(key) -> NDArray[Any]:
        return np.concatenate([b[key] for b in blocks])
    stamps = cat('stamp')
    order = np.argsort(stamps, kind='stable')

    def take(key) -> Array:
        return cat(key)[order]
    return RunSeries(joint_names=names, t=stamps[order].astype(float) * 1e-9,
                     q=take(('joint_states', 'position')), v=take(('joint_states', 'velocity')),
                     q_d=take('q_d'), tau=take(('joint_states', 'effort')),
                     tau_dis=take(('disturbance_true', 'effort')),
                     tau_dis_hat=take(('disturbance_estimate', 'effort')), report=report,
                     meta=meta)


def _masses(bag, topic: str) -> tuple[NDArray[np.int64], Array]:
    """Stamps (unique, sorted) and ``inertia.m`` of an InertiaStamped topic."""
    out: dict[int, float] = {}
    for _topic, msgtype, _log, data in bag.messages(topic):
        d = bag.decode(msgtype, data)
        try:
            stamp = d.header.stamp
            out.setdefault(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
                           float(d.inertia.m))
        except (AttributeError, TypeError, ValueError):
            raise BagError(f'{topic} is not a geometry_msgs/InertiaStamped') from None
    t = np.array(sorted(out), dtype=np.int64)
    return t, np.array([out[k] for k in t.tolist()], dtype=float)


def _weights(bag, topic: str) -> list[dict]:
    """The buckets weighed on ``payload_weight`` (DiagnosticArray), in stamp order, as rows
    of :func:`~.core.control.payload.read_weight`; a repeated stamp counts once."""
    from .core.control.payload import WEIGHT_STATUS, read_weight

    out: dict[int, dict] = {}
    for _topic, msgtype, _log, data in bag.messages(topic):
        d = bag.decode(msgtype, data)
        try:
            stamp = int(d.header.stamp.sec) * 1_000_000_000 + int(d.header.stamp.nanosec)
            for st in d.status:
                if st.name == WEIGHT_STATUS:
                    out.setdefault(stamp, read_weight(stamp, {kv.key: kv.value
                                                              for kv in st.values}))
        except (AttributeError, TypeError, ValueError, KeyError):
            raise BagError(f'{topic} is not a payload_weight DiagnosticArray') from None
    return [out[k] for k in sorted(out)]


def payload_cycles(run: RunSeries | RunAnalysis) -> list[dict]:
    """Per loaded swing of a dig-swing-dump bag: estimated vs true payload.

    From the weighings on ``payload_weight`` when the bag has them (the tare used
    included), else from the last reading of each swing on ``payload_estimate`` (see
    :func:`backhoe_dob.core.control.payload.cycles_from_readings`); [] without payload
    topics."""
    from .core.control.payload import cycles_from_readings

    p = run.payload
    if p.get('payload_weight'):
        tt, true = p.get('payload_true', (np.zeros(0, np.int64), np.zeros(0)))
        rows = []
        # a swing that paused (a hold) is weighed again when it ends: the newest of a cycle
        newest = {w['cycle']: w for w in p['payload_weight']}
        for w in newest.values():
            i = int(np.searchsorted(tt, w['end_ns'], side='right')) - 1
            m = float(true[i]) if i >= 0 else float('nan')
            rows.append({**w, 'true_kg': m, 'error_pct':
                         100.0 * (w['estimated_kg'] - m) / m if m > 0 else None})
        return rows
    if 'payload_estimate' not in p or 'payload_true' not in p:
        return []
    t, mass = p['payload_estimate']
    ts, std = p.get('payload_estimate_std', (t, np.full(len(t), np.nan)))
    std = std if np.array_equal(ts, t) else np.interp(t, ts, std) if len(ts) else \
        np.full(len(t), np.nan)
    return cycles_from_readings(t, mass, std, *p['payload_true'])


def load_run(path: str | Path) -> RunSeries:
    """Read a bag (see :func:`analyze_bag`) into aligned arrays.

    Raises
    ------
    BagError
        Unreadable bag, or one without the topics the analysis needs.
    """
    result = analyze_bag(path, keep_series=True)
    assert result.series is not None
    return result.series


# -- hydraulic runs (actuation: hydraulic) ---------------------------------------------------

def _by_stamp(bag, topic: str, field: str, names: list[str]) -> dict[int, Array]:
    """``{stamp: values of field in names' order}`` of a JointState topic, the first
    message of each stamp (a lockstep keep-alive repeats it)."""
    out: dict[int, Array] = {}
    for _topic, _type, _log, data in bag.messages(topic):
        msg = decode_joint_state(data)
        if msg.stamp_ns in out:
            continue
        values = dict(zip(msg.names, getattr(msg, field)))
        try:
            out[msg.stamp_ns] = np.array([values[n] for n in names], dtype=float)
        except KeyError as exc:
            raise BagError(f'{topic} has no {exc.args[0]}') from None
    return out


def hydraulic_series(path: str | Path, joint_names: tuple[str, ...]) -> dict[str, Array] | None:
    """A hydraulic bag's series aligned by stamp (states with their pressures and valve
    commands): ``t`` [s], ``q``, ``v``, ``pressure`` (measured, (N, 2n), p_A, p_B per joint
    [Pa]) and ``valve`` (commands, (N, n)); None for a bag without ``chamber_pressures`` and
    ``valve_command``."""
    from .topics import chamber_names
    bag = open_bag(path)
    try:
        present = {bare(name) for name, info in bag.topics().items() if info.message_count}
        if not {'chamber_pressures', 'valve_command'} <= present:
            return None
        names = list(joint_names)
        states = _by_stamp(bag, 'joint_states', 'position', names)
        rates = _by_stamp(bag, 'joint_states', 'velocity', names)
        pressure = _by_stamp(bag, 'chamber_pressures', 'effort', chamber_names(names))
        valve = _by_stamp(bag, 'valve_command', 'position', names)
    finally:
        bag.close()
    stamps = sorted(set(states) & set(pressure) & set(valve))
    return {'t': np.array(stamps, dtype=float) * 1e-9,
            'q': np.array([states[k] for k in stamps]).reshape(len(stamps), -1),
            'v': np.array([rates[k] for k in stamps]).reshape(len(stamps), -1),
            'pressure': np.array([pressure[k] for k in stamps]).reshape(len(stamps), -1),
            'valve': np.array([valve[k] for k in stamps]).reshape(len(stamps), -1)}


def energy_cycles(path: str | Path, run: RunAnalysis | RunSeries) -> list[dict]:
    """Energy per cycle of a hydraulic bag (pump, throttling, relief, ...: the rows of
    :func:`~.core.sim.hydraulic_plant.energy_of_cycles`), from its measured pressures and
    valve commands on the actuators of the configuration it records (``config``); [] for
    any other bag."""
    import json

    from .core.config import load_config
    from .core.sim.hydraulic_plant import energy_of_cycles

    custom = run.meta.get('custom', {})
    if custom.get('actuation') != 'hydraulic' or 'config' not in custom:
        return []
    cfg = load_config(overrides=json.loads(custom['config']))
    h = hydraulic_series(path, tuple(cfg.joint_names))
    if h is None or len(h['t']) < 2:
        return []
    return energy_of_cycles(cfg, h['t'], h['q'], h['v'], h['pressure'], h['valve'])
