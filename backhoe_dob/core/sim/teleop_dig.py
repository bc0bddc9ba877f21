"""The closed teleop loop offline: the node graph's core objects in its order, with the
haptic bridge's force shaping on the estimate (the passivity property test and
``bench/bench_frontend.py --part passivity`` run it)."""
from __future__ import annotations

from typing import Iterator, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..build import (make_controller, make_nominal_model, make_observer, make_plant,
                     make_true_model)
from ..model.wrench import tip_force_from_torque
from ..operator.commands import BucketTwist
from ..operator.haptic import ForceShaper, HapticConfig
from ..operator.teleop import TeleopConfig, TeleopIntegrator, joint_state_of

Array = NDArray[np.float64]


class TeleopDigStep(NamedTuple):
    """One 1 ms step of :func:`teleop_dig`: sim time [ns], the reference tip rate (2,)
    [m/s], the rendered force f (3,) [N, device frame], the true load F (3,) [N]."""

    t_ns: int
    tip_rate: Array
    f: Array
    F: Array


def teleop_dig(cfg, twist, start, seconds: float, *, guard: bool = True
               ) -> Iterator[TeleopDigStep]:
    """The closed teleop loop offline: the node graph's core objects in its order.

    The integrator turns the held ``twist`` (vx, vz, wy; sent at 50 Hz, as a device would)
    into the reference, the controller and the plant dig from ``start`` (x, z, phi; at
    rest), the observer estimates, and :class:`ForceShaper` renders the estimate, guarded by
    the commanded motion as the bridge does unless ``guard`` is false.  What the passivity
    property test and ``bench/bench_frontend.py --part passivity`` run.

    Parameters
    ----------
    cfg : SuiteConfig
    twist : (3,) floats
    start : (3,) floats
    seconds : float
        Sim time to run [s].
    guard : bool
    """
    true, nominal = make_true_model(cfg), make_nominal_model(cfg)
    plant = make_plant(cfg, true)
    q0 = np.zeros(true.nv)
    q0[list(true.planar_indices)] = true.planar_inverse(*start)
    plant.reset(q0)
    observer, controller = make_observer(cfg, nominal), make_controller(cfg, nominal)
    it = TeleopIntegrator(nominal, TeleopConfig.from_values(cfg.values))
    it.reset(0, start)
    shaper = ForceShaper(HapticConfig.from_values(cfg.values))
    motion = (float(twist[0]), 0.0, float(twist[1])) if guard else None
    for k in range(int(round(seconds / cfg.dt))):
        meas = plant.measure()
        tau_hat = observer.update(meas.t_ns, meas.q, meas.v, meas.tau)
        if k % 20 == 0:
            it.command(BucketTwist(*twist))
        it.step(meas.t_ns)
        q_d, v_d, a_d = joint_state_of(nominal, it.s, it.sd, it.sdd, it.arm)
        plant.step(controller.update(meas.q, meas.v, q_d, v_d, a_d, tau_hat))
        f = shaper.update(meas.t_ns, tip_force_from_torque(nominal, meas.q, tau_hat),
                          motion=motion)
        yield TeleopDigStep(meas.t_ns, np.array(it.sd[:2]), f, meas.force)
