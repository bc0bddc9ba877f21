"""observer_node: the disturbance observer (core DisturbanceObserver) on joint_states.

For every new state it publishes ``disturbance_estimate`` (JointState, effort = tau_dis_hat,
stamp = the state's) and ``bucket_wrench_estimate`` ((Jᵀ)⁺ tau_dis_hat).  A state with the
stamp of the previous one (a lockstep keep-alive) gets the same estimate again; an older,
non-finite, wrongly sized or wrongly named one is rejected and counted on ``diagnostics``.

On the dig-swing-dump cycle it also weighs the payload (core PayloadEstimator,
docs/payload.md): during each loaded swing ``payload_estimate`` (geometry_msgs/
InertiaStamped in the bucket frame: mass [kg], assumed centre and inertia) and
``payload_estimate_std`` (the same with its 1-σ uncertainty as the mass), every
``payload.publish_period`` of sim time and when the swing ends; that bucket's weighing
(mass, 1-σ, cycle, the tare used) on ``payload_weight`` (diagnostic_msgs/DiagnosticArray,
transient local) and on ``diagnostics``.

Holds and gaps (realtime): the observer integrates the momentum balance between two
states with the torque applied in between, which it cannot know across a gap in
``joint_states`` (lost or late states) or the impact of a hydraulic lock.  So after a gap
longer than ``GAP_PERIODS`` periods, and at the first state of a hold (marked
``frame_id = 'hydraulic_hold'`` by the plant), it restarts from the current momentum and
keeps its estimate (counted as ``restarts_gap`` / ``restarts_hold``), instead of reading
the lock's reaction or the missing torque as soil.  Lockstep never has either.

With ``actuation: hydraulic`` the applied torque is not the effort of ``joint_states`` but
the one the measured pressures give (``chamber_pressures``, core ForceLoop.applied:
``η (A_A p_A − A_B p_B − F̂_f)`` averaged over the step), as the core does offline: each
state waits for the pressures with its stamp (they come from the same reading, published
just before it), so τ̂ holds the soil load plus what the cylinder model misses.
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped, WrenchStamped
from sensor_msgs.msg import JointState

from ..core.errors import BackhoeError, InputError
from ..core.control.payload import make_payload_estimator, payload_frame, weight_message
from ..core.build import make_force_loop, make_nominal_model, make_observer
from ..core.control.supervision import HOLD_FRAME, StampGate, implausible_state
from ..core.model.wrench import tip_force_from_torque
from .conversions import (JointStateWire, accept_raw_joint_state, decode_pressures,
                          fill_diagnostic_array, fill_payload, fill_wrench)
from .diagnostics import Diagnostics
from .lifecycle import LoopNode
from .params import NodeParameters, check_params_files
from .ros_util import (ThrottledLogger, run_node, topic_qos)
from ..topics import chamber_names

FIELDS = ('position', 'velocity', 'effort')
STALE_NS = 100_000_000  # no state for 0.1 s: the next one may restart the stream
GAP_PERIODS = 5  # a longer gap between two states restarts the integration
HEARD_EVERY_NS = 250_000_000  # how often the readers of bucket_wrench_estimate are counted


class ObserverNode(LoopNode):
    """Publishes disturbance_estimate and bucket_wrench_estimate while active (a lifecycle
    node: `LoopNode`)."""

    def __init__(self) -> None:
        super().__init__('observer_node')
        self.params = NodeParameters(self, 'observer_node',
                                     on_change=self.when_configured(self.reconfigure))
        self.start()

    def configure(self) -> None:
        """The lifecycle's configure: the model, its kernels, the topics."""
        cfg = self.params.config
        self.names = list(cfg.joint_names)
        self.model = make_nominal_model(cfg)
        self.observer = make_observer(cfg, self.model)
        self.log = ThrottledLogger(self.get_logger())
        self.diag = Diagnostics(self)
        out = dict(writer=True, mode=cfg.mode)
        self.pub = self.create_publisher(JointState, 'disturbance_estimate',
                                         topic_qos('disturbance_estimate', **out))
        self.pub_wrench = self.create_publisher(WrenchStamped, 'bucket_wrench_estimate',
                                                topic_qos('bucket_wrench_estimate', **out))
        # every state counts for the integration, so a busy observer works through a short
        # backlog (100) rather than dropping states; each costs ~50 us
        self.create_subscription(JointState, 'joint_states', self.on_state, topic_qos(
            'joint_states', node='observer_node', mode=cfg.mode), raw=True)
        # raw CDR both ways on the 1 kHz topics (JointStateWire: ~50 us a message less)
        self.wire_state = JointStateWire(self.names, FIELDS, frame_ids=('', HOLD_FRAME))
        self.wire_effort = JointStateWire(self.names, ('effort',))
        self._msg_wrench = WrenchStamped()
        # actuation: hydraulic: the applied torque from the pressures read with the state
        self.pressure_torque = None
        self.pending = None  # (stamp, q, v, frame_id): a state waiting for its pressures
        self.pressures: tuple[int, object] | None = None  # (stamp, (2n,)) the newest
        if cfg.actuation == 'hydraulic':
            self.pressure_torque = make_force_loop(cfg, self.model)
            self.wire_pressures = JointStateWire(chamber_names(self.names), ('effort',))
            self.create_subscription(JointState, 'chamber_pressures', self.on_pressures,
                                     topic_qos('chamber_pressures', node='observer_node',
                                               mode=cfg.mode), raw=True)
        # the bucket wrench (a least-squares solve, ~35 us) only while someone reads it
        self._wrench_heard = True
        self._heard_at = -HEARD_EVERY_NS
        self.last_stamp: int | None = None
        self.gap_ns = int(round(GAP_PERIODS * cfg.dt * 1e9))
        self.held = False
        self.gate = StampGate(1_000_000_000, STALE_NS)
        self.payload = make_payload_estimator(cfg, self.model)
        if self.payload is not None:
            self.pub_payload = self.create_publisher(
                InertiaStamped, 'payload_estimate', topic_qos('payload_estimate', **out))
            self.pub_payload_std = self.create_publisher(
                InertiaStamped, 'payload_estimate_std', topic_qos('payload_estimate_std', **out))
            self.pub_weight = self.create_publisher(
                DiagnosticArray, 'payload_weight', topic_qos('payload_weight', **out))
            self._payload_args = (payload_frame(self.model), cfg.payload.com,
                                  cfg.payload.unit_inertia().tolist())
            self._msg_payload, self._msg_payload_std = InertiaStamped(), InertiaStamped()
        self.get_logger().info(
            f'observer ready: {cfg.observer_form} form, k0 {cfg.k0.tolist()}, estimates on '
            f'{self.pub.topic_name}' + (', payload weighed on ' + self.pub_payload.topic_name
                                         if self.payload is not None else ''))

    def reconfigure(self, cfg) -> None:
        """A new K0 (or form) takes effect at once; the estimate carries on from its value."""
        hat = self.observer.tau_dis_hat
        self.observer = make_observer(cfg, self.model)
        self.observer.reset(hat)
        if self.payload is not None:
            self.payload.reconfigure(cfg.k0, cfg.observer_form)
        self.last_stamp = None
        self.get_logger().info(f'observer gains now {cfg.k0.tolist()} ({cfg.observer_form})')

    def activate(self) -> None:
        """Active again after a hold: the states in between were not integrated."""
        if self.last_stamp is not None:
            self.restart('restarts_activate')

    def restart(self, why: str) -> None:
        """Integrate afresh from the next state's momentum, keeping the estimate."""
        self.observer.reset(self.observer.tau_dis_hat)
        if self.pressure_torque is not None:
            self.pressure_torque.reset()  # its average over a step starts afresh too
        if self.payload is not None:
            self.payload.restart()
        self.last_stamp = None
        self.diag.count(why)

    def implausible(self, arrays) -> str | None:
        m = self.model
        q, v, tau = arrays
        if self.pressure_torque is not None:
            tau = None  # on valves the effort is the plant's log; the pressures are read
        return implausible_state(q, v, tau, lower=m.lower, upper=m.upper,
                                 velocity_limit=m.velocity_limit, effort_limit=m.effort_limit)

    def on_state(self, data: bytes) -> None:
        if not self.active:  # inactive: holds its estimate, publishes nothing
            return
        now = time.monotonic_ns()
        got = accept_raw_joint_state(data, self.wire_state, self.gate, now, self.diag,
                                     self.log, 'states', check=self.implausible)
        if got is None:
            return
        (q, v, tau), stamp, frame_id = got
        if self.pressure_torque is None:
            self.estimate(stamp, q, v, tau, frame_id, now)
            return
        self.pending = (stamp, q, v, frame_id)
        if self.pressures is not None and self.pressures[0] == stamp:
            self.estimate_from_pressures(now)

    def on_pressures(self, data: bytes) -> None:
        """The transducers' reading of a state: kept until (or handed to) its state."""
        got = decode_pressures(data, self.wire_pressures, self.diag, self.log)
        if got is None:
            return
        stamp, p = got
        self.pressures = (stamp, p)
        if self.pending is not None and self.pending[0] == stamp:
            self.estimate_from_pressures(time.monotonic_ns())

    def estimate_from_pressures(self, now: int) -> None:
        stamp, q, v, frame_id = self.pending
        self.pending = None
        self.estimate(stamp, q, v, None, frame_id, now, self.pressures[1])

    def estimate(self, stamp: int, q, v, tau, frame_id: str, now: int,
                 pressure=None) -> None:
        """The estimate of one accepted state (``tau``: the torque applied over the step that
        ended at it; with ``pressure``, the one those pressures give) and what follows."""
        held = frame_id == HOLD_FRAME
        if self.gate.resynced:
            # the stream restarted (or a bad stamp got in): carry the estimate over
            self.restart('resyncs')
        elif self.last_stamp is not None and stamp != self.last_stamp:
            if held and not self.held:
                self.restart('restarts_hold')  # the lock's impact is not soil
            elif stamp - self.last_stamp > self.gap_ns:
                self.restart('restarts_gap')  # the torque over the gap is unknown
        self.held = held
        fresh = stamp != self.last_stamp
        if fresh:
            try:
                if pressure is not None:  # after a restart: its own, not an average
                    tau = self.pressure_torque.applied(q, v, pressure)
                hat = self.observer.update(stamp, q, v, tau)
            except InputError as exc:
                self.diag.count('states_rejected')
                self.log.warning('reject', 'rejected joint_states: %s', exc)
                return
            self.last_stamp = stamp
        else:
            hat = self.observer.tau_dis_hat
            self.diag.count('states_repeated')
        # the estimate first: the controller waits for it; the rest follows
        self.pub.publish(self.wire_effort.encode(stamp, hat))
        if fresh and self.payload is not None:
            self.weigh(stamp, q, v, hat)
        if now - self._heard_at > HEARD_EVERY_NS:
            self._wrench_heard = self.pub_wrench.get_subscription_count() > 0
            self._heard_at = now
        if self._wrench_heard:
            force = tip_force_from_torque(self.model, q, hat)
            self.pub_wrench.publish(fill_wrench(self._msg_wrench, stamp, force))
        self.diag.stamp_ns = stamp
        self.diag.count('estimates_published')

    def weigh(self, stamp: int, q, v, hat) -> None:
        """Feed the payload estimator; publish what it has (docs/payload.md)."""
        try:
            got = self.payload.update(stamp, q, v, hat)
        except InputError as exc:  # as the observer's: the sample is dropped
            self.log.warning('payload', 'payload estimator dropped a sample: %s', exc)
            return
        if got is None:
            return
        frame, com, unit = self._payload_args
        if got.final:  # the bucket's weighing, for a display or a fleet system
            est = self.payload
            self.pub_weight.publish(fill_diagnostic_array(DiagnosticArray(), weight_message(
                est.weighings[-1], est.tare, est.tare_model, est.tare_coefficients, frame)))
        if not (math.isfinite(got.mass) and math.isfinite(got.std)):
            return
        self.pub_payload.publish(fill_payload(self._msg_payload, stamp, got.mass, frame, com,
                                              unit))
        self.pub_payload_std.publish(fill_payload(self._msg_payload_std, stamp, got.std,
                                                  frame, com, unit))
        if got.final:
            self.diag.count('payloads_weighed')
            self.diag.values['payload_kg'] = f'{got.mass:.3f} ± {got.std:.3f} (cycle {got.cycle})'
            self.get_logger().info(f'bucket {got.cycle}: {got.mass:.2f} ± {got.std:.2f} kg')


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(ObserverNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
