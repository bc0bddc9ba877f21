"""Compiled kernels against Pinocchio, and the fused loop against the objects it chains."""
from __future__ import annotations

import numpy as np
import pytest

from backhoe_dob.core.model import kernels
from backhoe_dob.core.config import load_config, preset_names
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.metrics import run_metrics
from backhoe_dob.core.model.backhoe import TIP_FRAME, BackhoeModel
from backhoe_dob.core.sim.simulator import SERIES, simulate, simulate_batch

from ..conftest import FULL_CHAIN, URDF
from ..tolerance import assert_close_on_scale

#: True and mis-scaled (nominal) models, planar (swing locked) and full.
MODELS = {
    'planar': {},
    'planar-nominal': {'mass_scale': [0.9, 1.1, 0.8], 'inertia_scale': 1.2},
    'full': {'locked_joints': ()},
    'full-nominal': {'locked_joints': (), 'mass_scale': 0.9, 'inertia_scale': [1.1, 0.9, 1.0,
                                                                                 1.3]},
}


def test_the_compiled_kernels_are_built():
    """`make` builds them; a source tree nobody built would silently run slower."""
    assert kernels.available(), kernels.UNAVAILABLE


@pytest.mark.parametrize('name', MODELS)
def test_kernels_equal_pinocchio_at_a_thousand_random_states(name):
    model = BackhoeModel(URDF, **MODELS[name])
    kern = model.kernels
    rng = np.random.default_rng(hash(name) % 2**32)
    worst: dict[str, float] = {}
    for _ in range(1000):
        q, v, a = kernels.random_state(model.lower, model.upper, rng)
        v *= 3.0  # up to and beyond the velocity limits
        for key, err in kernels.compare_with_pinocchio(kern, model, q, v, a).items():
            worst[key] = max(worst.get(key, 0.0), err)
    assert set(worst) >= {'M', 'C', 'g', 'N', 'tau', 'qdd', 'aba', 'J', 'tip', 'R', 'p', 'CTv'}
    bad = {k: e for k, e in worst.items() if not e <= 1e-12}
    assert not bad, f'relative errors beyond 1e-12: {bad}'


def test_coriolis_kernel_satisfies_mdot_equals_c_plus_ct(full_model):
    kern = full_model.kernels
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, v, _ = kernels.random_state(full_model.lower, full_model.upper, rng)
        h = 1e-6
        Mdot = (kern.mass_matrix(q + h * v) - kern.mass_matrix(q - h * v)) / (2 * h)
        C = kern.coriolis_matrix(q, v)
        np.testing.assert_allclose(C + C.T, Mdot, rtol=0, atol=1e-6 * np.abs(Mdot).max())


def test_the_model_checks_its_kernels_when_it_builds_them(planar_model):
    kern = kernels.ChainKernels(planar_model.model, TIP_FRAME)
    assert kernels.check_chain(kern, planar_model, samples=4) <= 1e-12
    kernels.field(kern.chain, 'Chain', 'mass')[1] *= 1.001  # a chain that is not the model
    with pytest.raises(ConfigError, match='disagree with Pinocchio'):
        kernels.check_chain(kern, planar_model, samples=2)


def test_a_chain_the_kernels_do_not_implement_is_refused_with_the_way_out(tmp_path):
    urdf = URDF.read_text().replace(
        '<joint name="stick" type="revolute">', '<joint name="stick" type="prismatic">')
    path = tmp_path / 'prismatic.urdf'
    path.write_text(urdf)
    model = BackhoeModel(path)
    with pytest.raises(ConfigError, match='kernels: pinocchio'):
        model.kernels  # noqa: B018 - the property builds them


def test_unknown_kernels_value_is_a_config_error():
    with pytest.raises(ConfigError, match='kernels'):
        load_config(overrides={'kernels': 'numba'})


@pytest.mark.parametrize('preset', preset_names())
def test_fused_loop_equals_the_objects_called_one_by_one(preset):
    cfg = load_config(preset=preset, overrides={'duration': 3.0})
    fused, objects = simulate(cfg), simulate(cfg, fused=False)
    assert fused.meta['loop'] == 'fused' and objects.meta['loop'] == 'objects'
    for key in SERIES:
        np.testing.assert_array_equal(getattr(fused, key), getattr(objects, key),
                                      err_msg=key)


@pytest.mark.parametrize('overrides', [
    {'integrator': 'semi_implicit'}, {'observer_form': 'paper'}, {'use_dob': False},
    {'position_noise': 1e-4}, {'velocity_noise': 2e-3}, FULL_CHAIN], ids=str)
def test_fused_loop_equals_the_objects_for_every_variant(overrides):
    cfg = load_config(preset='tuned', overrides={'duration': 2.0, **overrides})
    fused, objects = simulate(cfg), simulate(cfg, fused=False)
    for key in SERIES:
        np.testing.assert_array_equal(getattr(fused, key), getattr(objects, key),
                                      err_msg=key)


@pytest.mark.parametrize('preset', preset_names())
def test_compiled_closed_loop_equals_pinocchio_on_every_preset(preset, closed_loop):
    compiled = closed_loop(preset)
    slow = closed_loop(preset, kernels='pinocchio')
    assert compiled.meta['kernels'] == 'compiled' and slow.meta['kernels'] == 'pinocchio'
    a = run_metrics(compiled.joint_names, compiled.q, compiled.q_d, compiled.tau_dis,
                    compiled.tau_dis_hat)
    b = run_metrics(slow.joint_names, slow.q, slow.q_d, slow.tau_dis, slow.tau_dis_hat)
    # different code on each side, through the closed loop: 1e-9 of each metric's scale
    for key in ('position_rms_rad', 'disturbance_rms_nm', 'peak_disturbance_nm'):
        assert_close_on_scale(getattr(a, key), getattr(b, key), rel=1e-9, err_msg=key,
                              names=compiled.joint_names)


def test_batch_runs_equal_single_runs_and_their_sums_equal_the_metrics():
    cfgs = [load_config(preset=p, overrides={'duration': 2.0})
            for p in ('tuned', 'tuned-mismatch', 'paper-sim')]
    cfgs.append(cfgs[0].replace(duration=1.0))  # another length: its own group
    batch = simulate_batch(cfgs, record=True)
    for cfg, row in zip(cfgs, batch):
        single = simulate(cfg)
        for key in SERIES:
            np.testing.assert_array_equal(getattr(row.result, key), getattr(single, key),
                                          err_msg=key)
        m = run_metrics(cfg.joint_names, single.q, single.q_d, single.tau_dis,
                        single.tau_dis_hat)
        np.testing.assert_allclose(row.position_rms_rad, m.position_rms_rad, rtol=1e-12)
        np.testing.assert_allclose(row.disturbance_rms_nm, m.disturbance_rms_nm, rtol=1e-12)
        np.testing.assert_array_equal(row.peak_disturbance_nm, m.peak_disturbance_nm)
        np.testing.assert_allclose(row.torque_peak_nm, np.abs(single.tau).max(axis=0),
                                   rtol=0)
        assert row.steps == len(single.t)


def test_batch_without_records_keeps_only_the_sums():
    cfg = load_config(preset='tuned', overrides={'duration': 1.0})
    rows = simulate_batch([cfg, cfg.replace(kp=[400.0])])
    assert all(r.result is None for r in rows)
    assert not np.array_equal(rows[0].position_rms_rad, rows[1].position_rms_rad)


def test_batch_refuses_what_it_cannot_fuse():
    cfg = load_config(overrides={'duration': 0.1, 'kernels': 'pinocchio'})
    with pytest.raises(ConfigError, match='kernels: compiled'):
        simulate_batch([cfg])


def test_on_step_hook_sees_the_same_steps_on_the_fused_loop():
    cfg = load_config(preset='tuned-mismatch', overrides={'duration': 0.3})
    seen: dict[str, list] = {'fused': [], 'objects': []}
    for fused in (True, False):
        rows = seen['fused' if fused else 'objects']
        simulate(cfg, fused=fused, on_step=lambda m, hat, ref, tau: rows.append(
            (m.t_ns, m.q.copy(), m.v.copy(), m.tau.copy(), m.tau_dis.copy(), m.force.copy(),
             hat.copy(), ref[0].copy(), ref[1].copy(), ref[2].copy(), tau.copy())))
    assert len(seen['fused']) == len(seen['objects']) == 300
    for a, b in zip(seen['fused'], seen['objects']):
        assert a[0] == b[0]
        for x, y in zip(a[1:], b[1:]):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize('bad', [np.zeros(2), np.zeros(4), [np.nan, 0.0, 0.0],
                                 [0.0, np.inf, 0.0], 'abc'], ids=repr)
def test_bad_input_is_refused_by_the_compiled_objects_as_by_pinocchio(bad, both_kernels):
    """Wrong sizes and non-finite values: the same InputError on both paths."""
    cfg = load_config(preset='tuned')
    from backhoe_dob.core.build import make_controller, make_nominal_model, make_observer
    model = make_nominal_model(cfg)
    ctrl, obs = make_controller(cfg, model), make_observer(cfg, model)
    q, z = np.array([0.3, -1.2, -1.0]), np.zeros(3)
    with pytest.raises(InputError):
        ctrl.update(bad, z, q, z, z, z)
    with pytest.raises(InputError):
        ctrl.update(q, z, q, z, z, bad)
    obs.update(0, q, z, z)
    if not (isinstance(bad, list) and np.isfinite(bad).all()):
        with pytest.raises(InputError):
            obs.update(1_000_000, q, z, bad)
    assert np.isfinite(obs.tau_dis_hat).all()


def test_without_the_extension_compiled_falls_back_to_pinocchio_with_one_warning(
        monkeypatch, caplog):
    """A source tree nobody built still runs, on the Pinocchio path, and says so once."""
    monkeypatch.setattr(kernels, '_k', None)
    monkeypatch.setattr(kernels, '_warned', False)
    monkeypatch.setattr(kernels, 'UNAVAILABLE', 'the compiled kernels are not built (test)')
    with caplog.at_level('WARNING', logger='backhoe_dob.kernels'):
        cfg = load_config(overrides={'duration': 0.05})
        result = simulate(cfg)
        simulate(cfg)
    assert result.meta == {'loop': 'objects', 'kernels': 'pinocchio'}
    warnings = [r for r in caplog.records if 'not built' in r.getMessage()]
    assert len(warnings) == 1
