"""The teleop reference as the controller gets it: the trajectory node's publishing rule
(SegmentStream, PaceMeter) and the controller's tracker, offline, against a sim/wall pace
that changes under them."""
from __future__ import annotations

import numpy as np
import pytest

from backhoe_dob.core.build import make_nominal_model
from backhoe_dob.core.config import PARAMS, load_config
from backhoe_dob.core.control.joint_trajectory import JointTrajectoryTracker, TrajectoryInput
from backhoe_dob.core.operator.commands import BucketTwist
from backhoe_dob.core.operator.teleop import TeleopConfig, TeleopIntegrator
from backhoe_dob.core.operator.teleop_stream import PaceMeter, SegmentStream

MS = 1_000_000
START = (1.9, 0.45, -1.5708)
SPEED = 0.2       # commanded tip speed [m/s], towards the cab (1.3 m of workspace)
DEADMAN = 0.5     # the node test's deadman [s of wall time]
TICK_MS = 20      # teleop.publish_period
TWIST_MS = 30     # the operator's twists


@pytest.fixture(scope='module')
def model():
    return make_nominal_model(load_config())


def session(model, pace_of, *, twists_until_s=4.0, wall_s=6.0):
    """The node's teleop tick every 20 ms of wall time, twists every 30 ms until
    `twists_until_s`, the controller receiving every segment at once; sim time runs at
    ``pace_of(wall seconds)``.  Returns (sim s, reference tip x, integrator tip x at the
    ticks or nan) sampled every wall millisecond."""
    values = {p.name: p.default for p in PARAMS}
    values['teleop.deadman_timeout'] = DEADMAN
    it = TeleopIntegrator(model, TeleopConfig.from_values(values))
    it.reset(0, START)
    stream, meter = SegmentStream(it), PaceMeter()
    tracker = JointTrajectoryTracker(model.joint_names, model.lower, model.upper,
                                     model.velocity_limit, 0.1)
    sim_ns = 0
    twist_wall = None
    out = []
    for w_ms in range(1, int(wall_s * 1000)):
        sim_ns += int(MS * pace_of(w_ms * 1e-3))
        wall_ns = w_ms * MS
        if w_ms % TWIST_MS == 0 and w_ms * 1e-3 < twists_until_s:
            it.command(BucketTwist(-SPEED, 0.0, 0.0))
            twist_wall = wall_ns
        at_tick = np.nan
        if w_ms % TICK_MS == 0:
            left = -1 if twist_wall is None else int(DEADMAN * 1e9) - (wall_ns - twist_wall)
            tick = stream.tick(sim_ns, wall_ns, left, meter.update(wall_ns, sim_ns))
            if tick.publish:
                t, q, v, a = it.segment()
                tracker.receive(TrajectoryInput(model.joint_names, it.t_ns, t.tolist(),
                                                q.tolist(), v.tolist(), a.tolist()),
                                sim_ns, q[0])
                stream.published(wall_ns)
            at_tick = it.pose[0]
        if tracker.plan is None:
            continue  # before the first tick
        q, _, _ = tracker.sample(sim_ns)
        out.append((sim_ns * 1e-9, model.planar_forward(np.asarray(q))[0], at_tick))
    return np.array(out)


PACES = {
    'steady 0.7': lambda w: 0.7,
    'rising 0.2 to 1.0': lambda w: 0.2 if w < 2.0 else 1.0,   # a lockstep run catching up
    'rising 0.3 to 1.5': lambda w: 0.3 if w < 2.0 else 1.5,
    'falling 1.0 to 0.2': lambda w: 1.0 if w < 2.0 else 0.2,
    'stalls': lambda w: 0.05 if int(w * 4) % 3 == 0 else 1.2,  # bursts and stalls
}


@pytest.mark.parametrize('pace', PACES.values(), ids=PACES.keys())
def test_the_reference_never_outruns_the_command_and_follows_the_integrator(model, pace):
    """The integrator only runs with a deadline a published segment carries: the
    controller's reference is the integrator's path at every tick, and the tip never moves
    faster than commanded.  (With every renewal taken and extensions every half deadman of
    wall time only, the reference raced at every deadman stop, 0.92 m/s at the steady pace,
    1.35 m/s at the rising one, and at 0.3 to 1.5 and in the bursts a segment was refused
    as too far or too fast.)"""
    s = session(model, pace)
    t, ref, at_tick = s[:, 0], s[:, 1], s[:, 2]
    dt = np.diff(t)
    speed = -np.diff(ref)[dt > 0] / dt[dt > 0]
    assert speed.max() < 1.01 * SPEED, speed.max()
    ticks = ~np.isnan(at_tick)
    np.testing.assert_allclose(ref[ticks], at_tick[ticks], atol=1e-3)  # knots' interpolation
    # it went somewhere, then came to rest after the last twist
    assert ref[0] - ref[-1] > 0.3
    assert abs(ref[-1] - ref[-200]) < 1e-9


def test_a_rising_pace_does_not_brake_a_held_command(model):
    """Extensions follow the published hold in sim time too: from 0.2 to 1.0 the reference
    keeps the commanded speed while twists keep coming (no stutter)."""
    s = session(model, PACES['rising 0.2 to 1.0'])
    t, ref = s[:, 0], s[:, 1]
    window = (t > t[1000]) & (t < t[3900])  # cruising, from wall 1 s to 3.9 s
    dt = np.diff(t[window])
    speed = -np.diff(ref[window]) / dt
    assert speed.min() > 0.98 * SPEED, speed.min()
