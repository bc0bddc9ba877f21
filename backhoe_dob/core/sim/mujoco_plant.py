"""The simulated backhoe on MuJoCo: a second, independent physics engine for the plant.

A drop-in for :class:`backhoe_dob.core.sim.plant.Plant` (``engine: mujoco``), standing in for the
paper's Adams co-simulation of section 4.2: the controller and observer keep computing on
Pinocchio, while the arm they drive is integrated by another engine from the same URDF.

Model
-----
``config/backhoe.urdf`` is loaded with MuJoCo's own URDF importer (the one source of truth;
nothing is re-typed), after two edits of the parsed XML, never of the file:

* every joint in ``locked_joints`` becomes ``fixed`` at its zero angle, as Pinocchio's
  reduced model locks it at the neutral configuration;
* a ``<mujoco><compiler fusestatic="false"/>`` block keeps the massless ``bucket_tip`` body
  (MuJoCo fuses the fixed-joint children of a URDF by default).

Then, so that both engines integrate the same equations: gravity ``(0, 0, -9.81)`` m/s²,
no joint damping, stiffness, armature or friction loss (the URDF has none; they are zeroed
all the same) and constraints disabled (``mjDSBL_CONSTRAINT``): MuJoCo would otherwise
enforce the URDF joint limits as soft constraints, which the Pinocchio plant does not.  The
arm has no collision geometry: the soil is :class:`SoilModel`, not MuJoCo contacts.

Step
----
Over a step ``dt`` the commanded torque is held (zero-order hold, as in :class:`Plant`) and
MuJoCo's ``mj_step`` integrates::

    M(q) q̈ + N(q, v) = tau + J(q)ᵀ (-F_L)      (qfrc_applied = tau; -F_L by mj_applyFT)
    v̇_d = b h |ṗ_tip|                            (until the bucket is full)

``F_L`` is the force of the bucket on the soil (:mod:`backhoe_dob.core.model.soil`), so the force
on the bucket is ``-F_L``, applied at the tip point of the ``bucket_tip`` body with
``mj_applyFT``; the tip position and velocity are MuJoCo's (``xpos`` and ``mj_jac``), and
the reported ``tau_dis = Jᵀ F_L`` uses MuJoCo's Jacobian.

The load depends on the state, so it is evaluated where the dynamics are: in MuJoCo's
passive-force callback (``mjcb_passive``, installed only for the duration of
:meth:`MujocoPlant.step` and chained to any callback already set), which MuJoCo calls at
every stage of its integrator with that stage's positions, rates and kinematics.  Holding
the load over the step instead (``xfrc_applied`` is an input, constant over the RK4
stages) is explicit in a stiff term: crawling through the soil, the load direction
``ṗ / sqrt(|ṗ|² + v_eps²)`` is a damper of ``F_r / v_eps`` (1e3 to 1e4 N s/m while digging)
on a tip of a few kg, near or past the stability limit of a force held over ``dt = 1 ms``;
a held load chatters from step to step there (measured with a stiffer soil, k_s = eps =
1000: step-to-step jumps a hundred times those of the stage-wise load).  ``v_d`` is
carried through the stages as in :class:`Plant` (``v_d + c_i dt f_(i-1)`` at stage ``i``,
weights 1/6, 1/3, 1/3, 1/6).

``integrator: rk4`` (default) is ``mjINT_RK4``, MuJoCo's classic four-stage Runge-Kutta:
the Pinocchio plant's scheme, so the two plants differ only by their rigid-body
algorithms and round-off.  ``semi_implicit`` is ``mjINT_EULER``, MuJoCo's semi-implicit
Euler, again the Pinocchio plant's other scheme (the implicit damping of MuJoCo's Euler
has no damping to act on here).  ``substeps`` > 1 splits each ``dt`` into that many MuJoCo
steps (torque still held over ``dt``), for convergence studies.

Sensor noise has the meaning it has in :class:`Plant`: Gaussian, from a generator seeded
with ``seed`` at every :meth:`MujocoPlant.reset`, added to what :meth:`MujocoPlant.measure`
returns, never to the state.  In hydraulic hold the joints are locked where they are.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..config import SuiteConfig
from ..errors import BackhoeError, ConfigError, InputError
from ..model.backhoe import TIP_FRAME, BackhoeModel
from .plant import Measurement
from ..model.soil import SoilModel

try:
    import mujoco
except ModuleNotFoundError as exc:  # optional engine: say how to get it, in one line
    if exc.name != 'mujoco':
        raise
    raise ConfigError('engine mujoco needs the mujoco package: pip install mujoco==4.0.1'
                      ) from None

Array = NDArray[np.float64]

GRAVITY = (0.0, 0.0, -9.81)
#: Stage times of classic RK4 as fractions of the step (MuJoCo's ``mjINT_RK4``)
_RK4_C = (0.0, 0.5, 0.5, 1.0)
INTEGRATORS = {'rk4': mujoco.mjtIntegrator.mjINT_RK4,
               'semi_implicit': mujoco.mjtIntegrator.mjINT_EULER}
_BAD_STATE = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
              mujoco.mjtWarning.mjWARN_BADQACC)


def urdf_to_mujoco_xml(urdf: str | Path, locked_joints: tuple[str, ...] = ()) -> str:
    """The URDF as MuJoCo should load it: locked joints fixed, static bodies kept.

    Parameters
    ----------
    urdf : path
        URDF file.
    locked_joints : tuple of str
        Joints to turn into ``fixed`` joints (at their zero angle).

    Returns
    -------
    str
        URDF text with a ``<mujoco>`` compiler block, for ``MjModel.from_xml_string``.
    """
    path = Path(urdf)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(f'cannot read URDF {path}: {exc}') from None
    joints = {j.get('name'): j for j in root.findall('joint')}
    for name in locked_joints:
        if name not in joints:
            raise ConfigError(f'locked joint {name!r} is not in {path.name}')
        joints[name].set('type', 'fixed')
        for tag in ('axis', 'limit', 'dynamics'):
            for el in joints[name].findall(tag):
                joints[name].remove(el)
    for old in root.findall('mujoco'):
        root.remove(old)
    ext = ET.SubElement(root, 'mujoco')
    ET.SubElement(ext, 'compiler', fusestatic='false', discardvisual='true',
                  balanceinertia='false', strippath='false')
    return ET.tostring(root, encoding='unicode')


def load_mujoco_model(urdf: str | Path, locked_joints: tuple[str, ...], *, dt: float,
                      integrator: str = 'rk4') -> mujoco.MjModel:
    """MuJoCo model of the URDF with the options that make it match the Pinocchio plant.

    See the module docstring for what is set and why.
    """
    if integrator not in INTEGRATORS:
        raise ConfigError(f'integrator must be one of {tuple(INTEGRATORS)}, not {integrator!r}')
    try:
        m = mujoco.MjModel.from_xml_string(urdf_to_mujoco_xml(urdf, tuple(locked_joints)))
    except ValueError as exc:  # MuJoCo's compiler errors
        raise ConfigError(f'MuJoCo cannot load {Path(urdf).name}: {exc}') from None
    m.opt.timestep = dt
    m.opt.integrator = INTEGRATORS[integrator]
    m.opt.gravity[:] = GRAVITY
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    m.dof_damping[:] = 0.0
    m.dof_armature[:] = 0.0
    m.dof_frictionloss[:] = 0.0
    m.jnt_stiffness[:] = 0.0
    return m


class _Views:
    """Arrays of one ``MjData`` the plant reads every stage (views, valid for its lifetime)."""

    __slots__ = ('data', 'tip', 'qpos', 'qvel', 'passive', 'applied')

    def __init__(self, d: mujoco.MjData, tip: int) -> None:
        self.data = d
        self.tip = d.xpos[tip]
        self.qpos, self.qvel = d.qpos, d.qvel
        self.passive, self.applied = d.qfrc_passive, d.qfrc_applied


class MujocoPlant:
    """Integrate the backhoe with the soil load on MuJoCo; same interface as ``Plant``.

    Parameters
    ----------
    cfg : SuiteConfig
        Uses ``urdf_path``, ``locked_joints``, ``dt``, ``integrator``, ``soil``,
        ``position_noise``, ``velocity_noise`` and ``seed``.
    model : BackhoeModel
        The true Pinocchio model of the same URDF: gives the joint order (``joint_names``)
        and is checked against MuJoCo's (mass matrix and gravity at the zero configuration),
        so a model with scaled inertias or of another file is refused.
    substeps : int
        MuJoCo steps per control period ``dt`` (``opt.timestep = dt / substeps``); 1, the
        default, integrates with the Pinocchio plant's step.

    Attributes
    ----------
    q, v : (n,) arrays
        Joint angles [rad] and rates [rad/s], in ``model.joint_names`` order.
    v_d : float
        Soil collected in the bucket [m³].
    t_ns : int
        Sim time [ns]; ``dt`` [s] and ``dt_ns`` [ns] the control period.
    tau : (n,) array
        Torque applied over the last step [N m].
    held : bool
        Whether the last step was a hydraulic hold.
    mj_model, mj_data : mujoco.MjModel, mujoco.MjData
        The MuJoCo model (``opt.timestep = dt / substeps``) and its state.
    """

    def __init__(self, cfg: SuiteConfig, model: BackhoeModel, *,
                 substeps: int = 1) -> None:
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError(f'substeps must be a positive integer, got {substeps!r}')
        self.model = model
        self.soil = SoilModel(cfg.soil)
        self.dt = cfg.dt
        self.dt_ns = int(round(cfg.dt * 1e9))
        self.substeps = substeps
        self.integrator = cfg.integrator
        self.position_noise = cfg.position_noise
        self.velocity_noise = cfg.velocity_noise
        self.seed = cfg.seed
        m = load_mujoco_model(cfg.urdf_path, cfg.locked_joints, dt=cfg.dt / substeps,
                              integrator=cfg.integrator)
        self.mj_model = m
        self.mj_data = mujoco.MjData(m)
        self._scratch = mujoco.MjData(m)
        n = model.nv
        names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt))
        if (m.nv != n or sorted(names) != sorted(model.joint_names)
                or any(t != mujoco.mjtJoint.mjJNT_HINGE for t in m.jnt_type)):
            raise ConfigError(f'MuJoCo loads the joints {list(names)} from '
                              f'{Path(cfg.urdf_path).name}, the model moves '
                              f'{list(model.joint_names)}: both must be the same revolute joints')
        jid = [names.index(name) for name in model.joint_names]
        #: MuJoCo qpos and qvel address of each joint, in ``model.joint_names`` order
        self._qadr = np.array([m.jnt_qposadr[j] for j in jid])
        self._vadr = np.array([m.jnt_dofadr[j] for j in jid])
        self._tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TIP_FRAME)
        if self._tip < 0:
            raise ConfigError(f'MuJoCo model of {Path(cfg.urdf_path).name} has no body '
                              f'{TIP_FRAME!r}')
        self._swing = (model.joint_names.index('swing') if 'swing' in model.joint_names
                       else None)
        #: None when MuJoCo's dof order is the model's (the usual case): plain copies then
        self._perm = (None if np.array_equal(self._qadr, np.arange(n))
                      and np.array_equal(self._vadr, np.arange(n)) else self._vadr)
        self._jacp = np.zeros((3, m.nv))
        self._h = float(m.opt.timestep)
        self._stages = 4 if m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 else 1
        self._bad = tuple(int(w) for w in _BAD_STATE)
        self._zero_torque = np.zeros(n)
        self._zero_force = np.zeros(3)
        self._main = _Views(self.mj_data, self._tip)
        self._aux = _Views(self._scratch, self._tip)
        self._check_against(model)
        self.reset(np.zeros(n))

    # -- construction helpers ------------------------------------------------------------
    def _check_against(self, model: BackhoeModel) -> None:
        """Refuse a Pinocchio model that is not the true model of this URDF (1e-6 relative)."""
        q = np.zeros(model.nv)
        M, N = self.mass_matrix(q), self.nonlinear_effects(q, q)
        M_ref, G_ref = model.mass_matrix(q), model.gravity(q)
        if (np.max(np.abs(M - M_ref)) > 1e-6 * np.max(np.abs(M_ref))
                or np.max(np.abs(N - G_ref)) > 1e-6 * max(np.max(np.abs(G_ref)), 1.0)):
            raise ConfigError('the plant model does not match the URDF MuJoCo loads (scaled '
                              'inertias, or another file?): MujocoPlant needs the true model')

    def _set_state(self, d: mujoco.MjData, q: Array, v: Array) -> None:
        d.qpos[self._qadr] = q
        d.qvel[self._vadr] = v

    # -- MuJoCo's view of the dynamics, for cross-checks ---------------------------------
    def mass_matrix(self, q: Array) -> Array:
        """MuJoCo's joint-space inertia M(q) [kg m²] (``mj_fullM``), shape (n, n)."""
        d = self._scratch
        self._set_state(d, q, np.zeros(len(q)))
        mujoco.mj_forward(self.mj_model, d)
        nv = self.mj_model.nv
        M = np.zeros((nv, nv))
        mujoco.mj_fullM(self.mj_model, d, M)
        return M[np.ix_(self._vadr, self._vadr)]

    def nonlinear_effects(self, q: Array, v: Array) -> Array:
        """MuJoCo's bias force ``qfrc_bias`` = C(q, v) v + G(q) [N m], shape (n,)."""
        d = self._scratch
        self._set_state(d, q, v)
        mujoco.mj_forward(self.mj_model, d)
        return d.qfrc_bias[self._vadr]

    def forward_dynamics(self, q: Array, v: Array, tau: Array) -> Array:
        """MuJoCo's q̈ = M⁻¹ (tau - N) [rad/s²] for joint torques ``tau`` [N m], no soil."""
        d = self._scratch
        self._set_state(d, q, v)
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[self._vadr] = tau
        d.xfrc_applied[:] = 0.0
        mujoco.mj_forward(self.mj_model, d)
        return d.qacc[self._vadr]

    # -- state ---------------------------------------------------------------------------
    @property
    def q(self) -> Array:
        """Joint angles [rad], model joint order."""
        return self._q

    @q.setter
    def q(self, value: Array) -> None:
        self._q = np.array(value, dtype=float)
        self.mj_data.qpos[self._qadr] = self._q
        self._load = None

    @property
    def v(self) -> Array:
        """Joint rates [rad/s], model joint order."""
        return self._v

    @v.setter
    def v(self, value: Array) -> None:
        self._v = np.array(value, dtype=float)
        self.mj_data.qvel[self._vadr] = self._v
        self._load = None

    def reset(self, q0: Array, v0: Array | None = None) -> None:
        """Start at rest (or at ``v0``) at ``q0``, empty bucket, t = 0."""
        n = self.model.nv
        q0 = np.array(q0, dtype=float)
        v0 = np.zeros(n) if v0 is None else np.array(v0, dtype=float)
        if q0.shape != (n,) or v0.shape != (n,) or not (
                np.all(np.isfinite(q0)) and np.all(np.isfinite(v0))):
            raise InputError(f'reset needs {n} finite joint angles and rates, got '
                             f'{q0.tolist()}, {v0.tolist()}')
        d = self.mj_data
        mujoco.mj_resetData(self.mj_model, d)
        self._set_state(d, q0, v0)
        self._q, self._v = q0, v0
        self.v_d = 0.0
        self.t_ns = 0
        self.tau = np.zeros(n)
        self.held = False
        self.rng = np.random.default_rng(self.seed)
        self._load: tuple[Array, Array, float] | None = None
        self._warnings = d.warning.number  # a view: MuJoCo's counters of bad states
        self._warned = self._bad_count()
        self._vd0, self._fills = 0.0, []
        self._chained = None

    # -- load ----------------------------------------------------------------------------
    def _tip_force(self, w: _Views, v_d: float, *, kinematics: bool = True
                   ) -> tuple[float, float, float, float] | None:
        """Load F_L (x, y, z) [N] and fill rate [m³/s] at the state of ``w``; None in the air.

        ``kinematics`` runs MuJoCo's position stage on the data first (``mj_kinematics``,
        and ``mj_comPos`` for the Jacobian when the tip is in the soil); inside ``mj_step``
        MuJoCo has done it already.  Leaves the tip's Jacobian in ``self._jacp``.
        """
        m, d = self.mj_model, w.data
        if kinematics:
            mujoco.mj_kinematics(m, d)
        px, py, pz = w.tip.tolist()
        if self._swing is None:
            ex, ey = 1.0, 0.0
        else:
            s = float(w.qpos[self._qadr[self._swing]])
            ex, ey = math.cos(s), math.sin(s)
        x = px * ex + py * ey
        if self.soil.ground_height(x) <= pz:
            return None
        if kinematics:
            mujoco.mj_comPos(m, d)
        J = self._jacp
        mujoco.mj_jac(m, d, J, None, w.tip, self._tip)
        vx, vy, vz = (J @ w.qvel).tolist()
        Fx, Fz, _, fill = self.soil.load(x, pz, vx * ex + vy * ey, vz, v_d)
        return Fx * ex, Fx * ey, Fz, fill

    def _tip_load(self, w: _Views, v_d: float) -> tuple[Array, Array, float]:
        """tau_dis = Jᵀ F_L (n,) [N m], F_L (3,) [N] and fill rate at the state of ``w``."""
        out = self._tip_force(w, v_d)
        if out is None:
            return self._zero_torque, self._zero_force, 0.0
        F = np.array(out[:3])
        tau_dis = F @ self._jacp
        return (tau_dis if self._perm is None else tau_dis[self._perm]), F, out[3]

    def load(self, q: Array, v: Array, v_d: float) -> tuple[Array, Array, float]:
        """Loading torque tau_dis (n,) [N m], load F_L (3,) [N] and filling rate [m³/s].

        Evaluated on MuJoCo's kinematics at ``(q, v)`` with ``v_d`` [m³] in the bucket; the
        plant's state is untouched.
        """
        self._set_state(self._scratch, np.asarray(q, dtype=float), np.asarray(v, dtype=float))
        tau_dis, F, fill = self._tip_load(self._aux, float(v_d))
        return tau_dis.copy(), F.copy(), fill

    def _current_load(self) -> tuple[Array, Array, float]:
        """Load at the current state, once per step (measure and step share it)."""
        if self._load is None:
            self._load = self._tip_load(self._main, self.v_d)
        return self._load

    def _bad_count(self) -> int:
        w = self._warnings
        return int(sum(w[i] for i in self._bad))

    def _passive(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        """``mjcb_passive`` while this plant steps: add the soil load of the current stage.

        MuJoCo calls it once per evaluation of the dynamics, i.e. at each RK4 stage ``i``
        with the stage's positions, rates and kinematics in ``d``.  The soil volume of the
        stage is the RK4 one, ``v_d + c_i h f_(i-1)``; the force ``-F_L`` at the tip goes
        into ``qfrc_passive`` through ``mj_applyFT``.
        """
        if d is not self.mj_data:  # another model's step: not ours to load
            if self._chained is not None:
                self._chained(m, d)
            return
        fills = self._fills
        i = len(fills)
        if i == 0 and self._load is not None:  # stage 1 is the state measure() saw
            tau_dis, F, fill = self._load
            force = None if tau_dis is self._zero_torque else F.tolist()
        else:
            vd = self._vd0 + _RK4_C[i] * self._h * fills[-1] if i else self._vd0
            out = self._tip_force(self._main, vd, kinematics=False)
            force, fill = (None, 0.0) if out is None else (out[:3], out[3])
        fills.append(fill)
        if force is not None:
            fx, fy, fz = force
            mujoco.mj_applyFT(m, d, np.array((-fx, -fy, -fz)), self._zero_force,
                              self._main.tip, self._tip, self._main.passive)

    # -- stepping ------------------------------------------------------------------------
    def step(self, tau: Array) -> None:
        """Advance one period ``dt`` with ``tau`` [N m] held (``substeps`` ``mj_step``)."""
        tau = np.array(tau, dtype=float)
        if tau.shape != self._v.shape or not math.isfinite(sum(tau.tolist())):
            raise InputError(f'step needs {self._v.size} finite torques, got {tau.tolist()}')
        m, d, w = self.mj_model, self.mj_data, self._main
        if self._perm is None:
            w.applied[:] = tau
        else:
            w.applied[self._perm] = tau
        h, cap, rk4 = self._h, self.soil.params.bucket_volume, self._stages == 4
        self._chained = mujoco.get_mjcb_passive()
        mujoco.set_mjcb_passive(self._passive)
        try:
            for _ in range(self.substeps):
                self._vd0, self._fills = self.v_d, []
                mujoco.mj_step(m, d)
                f = self._fills
                if len(f) != self._stages:
                    raise BackhoeError(f'MuJoCo evaluated the dynamics {len(f)} times in one '
                                       f'step, the plant expects {self._stages}')
                rate = (f[0] + 2.0 * (f[1] + f[2]) + f[3]) / 6.0 if rk4 else f[0]
                if rate:
                    self.v_d = min(self.v_d + h * rate, cap)
                self._load = None
        finally:
            mujoco.set_mjcb_passive(self._chained)
            self._chained = None
        warned = self._bad_count()
        if warned != self._warned:
            self._warned = warned
            raise BackhoeError(f'MuJoCo plant diverged at t = {self.t_ns * 1e-9:.3f} s '
                               '(non-finite or huge state, which MuJoCo reset)')
        if self._perm is None:
            self._q, self._v = w.qpos.copy(), w.qvel.copy()
        else:
            self._q, self._v = w.qpos[self._qadr], w.qvel[self._vadr]
        self.tau = tau
        self.held = False
        self.t_ns += self.dt_ns
        d.time = self.t_ns * 1e-9

    def hold(self) -> None:
        """Hydraulic hold for one step: joints locked where they are, no torque applied."""
        self._v = np.zeros_like(self._v)
        self.mj_data.qvel[:] = 0.0
        self.tau = np.zeros_like(self.tau)
        self._load = None
        self.held = True
        self.t_ns += self.dt_ns
        self.mj_data.time = self.t_ns * 1e-9

    def measure(self) -> Measurement:
        """Sensor reading at the current time, with the true load for logging."""
        tau_dis, F, _ = self._current_load()
        q, v = self._q, self._v
        if self.position_noise > 0.0:
            q = q + self.rng.normal(0.0, self.position_noise, q.shape)
        if self.velocity_noise > 0.0:
            v = v + self.rng.normal(0.0, self.velocity_noise, v.shape)
        return Measurement(t_ns=self.t_ns, q=q.copy(), v=v.copy(), tau=self.tau.copy(),
                           tau_dis=tau_dis.copy(), force=F.copy())
