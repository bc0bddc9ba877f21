"""The closed teleop loop offline: the node graph's core objects in its order, with the
haptic bridge's force shaping on the estimate (the passivity property test,
``bench/bench_frontend.py --part passivity`` and the teleop weighing test run it)."""
from __future__ import annotations

from typing import Callable, Iterator, NamedTuple, Sequence, Union

import numpy as np
from numpy.typing import NDArray

from ..build import (make_controller, make_nominal_model, make_observer, make_plant,
                     make_true_model)
from ..model.wrench import tip_force_from_torque
from ..operator.commands import BucketTwist
from ..operator.haptic import ForceShaper, HapticConfig
from ..operator.teleop import TeleopConfig, TeleopIntegrator, joint_state_of

Array = NDArray[np.float64]

#: What the operator holds: one twist for the whole run, or the twist at a sim time [s]
#: (vx, vz, wy and optionally the swing rate wz, as :class:`BucketTwist`).
Script = Union[Sequence[float], Callable[[float], Sequence[float]]]


class TeleopDigStep(NamedTuple):
    """One 1 ms step of :func:`teleop_dig`: sim time [ns], the reference tip rate (2,)
    [m/s], the rendered force f (3,) [N, device frame], the true load F (3,) [N]; the
    measured q, v and the observer's estimate ``tau_hat`` (n,) the payload estimator
    reads, and the soil the plant's bucket holds [kg]."""

    t_ns: int
    tip_rate: Array
    f: Array
    F: Array
    q: Array
    v: Array
    tau_hat: Array
    payload: float


def teleop_dig(cfg, twist: Script, start, seconds: float, *, guard: bool = True,
               swing: float = 0.0) -> Iterator[TeleopDigStep]:
    """The closed teleop loop offline: the node graph's core objects in its order.

    The integrator turns the operator's ``twist`` (sent at 50 Hz, as a device would) into
    the reference, the controller and the plant dig from ``start`` (x, z, phi; at rest,
    the swing at ``swing``), the observer estimates, and :class:`ForceShaper` renders the
    estimate, guarded by the commanded motion as the bridge does unless ``guard`` is false.

    Parameters
    ----------
    cfg : SuiteConfig
    twist : (3,) or (4,) floats, or a callable of the sim time [s] returning them
    start : (3,) floats
    seconds : float
        Sim time to run [s].
    guard : bool
    swing : float
        The swing angle to start at [rad] (a chain with a swing joint).
    """
    true, nominal = make_true_model(cfg), make_nominal_model(cfg)
    plant = make_plant(cfg, true)
    q0, _, _ = joint_state_of(true, start, (0.0, 0.0, 0.0), swing=(swing, 0.0, 0.0))
    plant.reset(q0)
    observer, controller = make_observer(cfg, nominal), make_controller(cfg, nominal)
    it = TeleopIntegrator(nominal, TeleopConfig.from_values(cfg.values))
    it.reset(0, start, swing=(swing, 0.0))
    shaper = ForceShaper(HapticConfig.from_values(cfg.values))
    held = None if callable(twist) else BucketTwist(*twist)
    for k in range(int(round(seconds / cfg.dt))):
        meas = plant.measure()
        tau_hat = observer.update(meas.t_ns, meas.q, meas.v, meas.tau)
        if k % 20 == 0:
            it.command(held if held is not None else BucketTwist(*twist(meas.t_ns * 1e-9)))
        it.step(meas.t_ns)
        cmd = it.cmd
        motion = (cmd.vx, 0.0, cmd.vz) if guard else None
        q_d, v_d, a_d = joint_state_of(nominal, it.s, it.sd, it.sdd, it.arm, it.psi)
        plant.step(controller.update(meas.q, meas.v, q_d, v_d, a_d, tau_hat))
        f = shaper.update(meas.t_ns, tip_force_from_torque(nominal, meas.q, tau_hat),
                          motion=motion)
        yield TeleopDigStep(meas.t_ns, np.array(it.sd[:2]), f, meas.force, meas.q, meas.v,
                            np.array(tau_hat), meas.payload)
