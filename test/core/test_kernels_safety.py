"""The compiled kernels refuse bad blocks instead of crashing: one test per finding of issue 20.

Each hostile call runs in a forked child (test/forkcase.py), so a regression that crashes
fails its test instead of killing pytest; the plain build shows the refusal, the sanitize
tier (make sanitize) runs these under ASan/UBSan too, and fuzzes far more.
"""
from __future__ import annotations

import threading

import numpy as np
import pytest

from backhoe_dob.core.model import kernels
from backhoe_dob.core.config import load_config
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.sim.simulator import _records, _Run
from backhoe_dob.core.control.trajectory import PiecewiseQuintic

from ..conftest import FULL_CHAIN
from ..forkcase import run_forked

pytestmark = pytest.mark.skipif(not kernels.available(), reason=kernels.UNAVAILABLE)
k = kernels._k


@pytest.fixture(scope='module')
def runs() -> dict[str, _Run]:
    """Short runs of the planar (3 joints) and full (4 joints, swing) chains."""
    return {'planar': _Run.build(load_config(preset='tuned', overrides={'duration': 0.05})),
            'full': _Run.build(load_config(preset='tuned',
                                           overrides={**FULL_CHAIN, 'duration': 0.05}))}


def refused(fn, *words: str) -> None:
    """``fn()`` in a child raises KernelInputError whose message has ``words``."""
    out = run_forked(fn)
    assert out.clean, out.describe()
    assert out.status == 'raised' and out.exc_type == 'KernelInputError', out.describe()
    for word in words:
        assert word in out.message, out.describe()


def returned(fn) -> None:
    out = run_forked(fn)
    assert out.clean and out.status == 'returned', out.describe()


def at(block: np.ndarray, value: float, *path: tuple[str, str]) -> np.ndarray:
    """A copy of ``block`` with the field at ``path`` (nested (struct, field) pairs) set."""
    b = block.copy()
    b[sum(kernels.offset(s, f) for s, f in path)] = value
    return b


def test_forkcase_sees_a_crash_and_a_clean_exception():
    """The harness itself: a segfault is a signal (or, under ASan, its report and exit
    status 1), not a pass."""
    import ctypes
    crash = run_forked(lambda: ctypes.string_at(1))
    assert crash.status in ('signal', 'exit') and not crash.clean, crash.describe()
    fine = run_forked(lambda: int('x'))
    assert fine.clean and fine.status == 'raised' and fine.exc_type == 'ValueError'


# -- 1. quintic at a NaN time; knots with NaN -------------------------------------------------
def test_quintic_refuses_a_nan_time_and_reads_only_a_bracketing_segment(runs):
    smp = runs['planar'].sampler
    d = smp._first.size
    refused(lambda: k.quintic(smp.t, smp._Kflat, smp._first, smp._last, float('nan'),
                              np.empty(3 * d)), 'reference time must be finite')
    knots = np.array([0.0, 1.0, np.nan])
    K = np.zeros(2 * 18 * d)
    for t in (0.5, 2.0):  # a non-finite end knot: refused at any time
        refused(lambda: k.quintic(knots, K, smp._first, smp._last, t, np.empty(3 * d)),
                'knots')
    # an inner NaN knot is refused where it bounds the segment t falls in, and harmless
    # (never read) elsewhere: the kernel checks the segment it evaluates, in O(1)
    knots = np.array([0.0, np.nan, 2.0, 3.0])
    K = np.arange(3 * 18 * d, dtype=float)
    refused(lambda: k.quintic(knots, K, smp._first, smp._last, 1.5, np.empty(3 * d)),
            'knots')
    returned(lambda: k.quintic(knots, K, smp._first, smp._last, 2.5, np.empty(3 * d)))


@pytest.mark.parametrize('kern', ['compiled', 'pinocchio'])
def test_piecewise_quintic_refuses_non_finite_knots_and_times_alike_on_both_paths(kern):
    z = np.zeros((3, 2))
    with pytest.raises(ConfigError, match='finite and strictly increasing'):
        PiecewiseQuintic(np.array([0.0, 1.0, np.nan]), z, z, z, kernels=kern)
    pq = PiecewiseQuintic(np.array([0.0, 1.0, 2.0]), z, z, z, kernels=kern)
    for t in (float('nan'), float('inf'), -float('inf'), np.float64('nan')):
        with pytest.raises(InputError, match=r'^reference time must be finite, got '
                                             rf'{float(t)!r}$'):
            pq.evaluate(t)
    assert np.all(pq.evaluate(5.0)[1] == 0.0)


# -- 2. index fields of the parameter blocks ----------------------------------------------------
PLANT_INDICES = [
    ('tip_parent', [('PlantP', 'chain'), ('Chain', 'tip_parent')], (-1, 3, 7, np.nan, 1e300)),
    ('swing', [('PlantP', 'swing')], (-2, 3, 7, np.nan, -np.inf)),
    ('payload link', [('PlantP', 'payload'), ('Payload', 'link')], (-1, 3, 8, np.nan)),
    ('ground points ng', [('PlantP', 'soil'), ('Soil', 'ng')], (0, 65, 1000, np.nan)),
    ('joint count n', [('PlantP', 'chain'), ('Chain', 'n')], (0, 9, -np.inf, np.nan, 2.5)),
]


@pytest.mark.parametrize('name,path,values', PLANT_INDICES, ids=[p[0] for p in PLANT_INDICES])
def test_plant_index_fields_out_of_range_are_refused(runs, name, path, values):
    plant = runs['planar'].plant
    P, S, z = plant._P, plant._S, np.zeros(3)
    for value in values:
        bad = at(P, value, *path)
        refused(lambda: k.plant_step(bad, S.copy(), z), name, 'must be an integer in')
        refused(lambda: k.plant_update_load(bad, S.copy()), name)
        refused(lambda: k.payload_torque(bad, z, z, 0.1, z, np.empty(3)), name)


def test_chain_index_fields_out_of_range_are_refused(runs):
    chain = runs['planar'].plant.model.kernels.chain
    q = np.zeros(3)
    for value in (-1, 3, 7, np.nan):
        bad = at(chain, value, ('Chain', 'tip_parent'))
        refused(lambda: k.tip(bad, q, np.empty(3), np.empty(9), np.empty(9)), 'tip_parent')
    for value in (0, 9, 1e300, np.nan, np.inf):
        bad = at(chain, value, ('Chain', 'n'))
        refused(lambda: k.crba(bad, q, np.empty(9)), 'joint count n')
    obs, ctrl = runs['planar'].observer, runs['planar'].controller
    bad = at(obs._P, np.nan, ('ObsP', 'chain'), ('Chain', 'n'))
    refused(lambda: k.obs_update(bad, obs._S.copy(), 0, q, q, q, np.empty(3)), 'n')
    bad = at(ctrl._P, 100, ('CtrlP', 'chain'), ('Chain', 'n'))
    refused(lambda: k.ctrl_update(bad, q, q, q, q, q, None, np.empty(3), np.empty(3)), 'n')


def test_plant_block_refuses_bad_indices_in_python(runs):
    plant = runs['planar'].plant
    chain = plant.model.kernels.chain
    kw = {'dt': plant.dt, 'rk4': plant.integrator == 'rk4'}
    for swing in (7, 3, -2, 1.0, True):
        with pytest.raises(ConfigError, match='swing must be a joint index in -1..2'):
            kernels.plant_block(chain, plant.soil, swing=swing, **kw)
    for link in (8, -1, 0.5):
        with pytest.raises(ConfigError, match='payload link'):
            kernels.plant_block(chain, plant.soil, swing=-1, **kw,
                                payload={'density': 1.0, 'link': link})
    with pytest.raises(ConfigError, match='no field'):
        kernels.plant_block(chain, plant.soil, swing=-1, payload={'mass': 1.0}, **kw)
    with pytest.raises(ConfigError, match='joints'):
        kernels.plant_block(at(chain, 9, ('Chain', 'n')), plant.soil, swing=-1, **kw)
    P = kernels.plant_block(chain, plant.soil, swing=-1, **kw)
    assert np.array_equal(P, plant._P)


# -- 3. run's size arithmetic -------------------------------------------------------------------
def test_run_refuses_sizes_that_would_wrap(runs):
    run = runs['full']  # 4 joints, as the case
    d = run.loop_dict(_records(run.steps, 4), None)
    refused(lambda: k.run([d], 2 ** 61, 0), 'steps')
    refused(lambda: k.run([d], 2 ** 59, 0))
    refused(lambda: k.run([d], 1, 2 ** 62), 'offset')
    refused(lambda: k.run([d], 2 ** 60 - 10, 20), 'steps + offset')
    refused(lambda: k.run([d], run.steps + 1, 0), 'needs')
    refused(lambda: k.run([d], -1, 0), 'steps')
    with pytest.raises(InputError, match='closed loop not started: steps'):
        kernels.run([dict(d)], 2 ** 61, 0)
    returned(lambda: k.run([d], run.steps, 0))


# -- 4. run holds its own references ------------------------------------------------------------
class _Index:
    def __init__(self, value, action):
        self.value, self.action = value, action

    def __index__(self):
        self.action()
        return self.value


def test_run_holds_the_list_and_dicts_while_user_code_and_other_threads_run(runs):
    run = runs['planar']

    def cleared_by_index():
        sims = [run.loop_dict(_records(run.steps, 3), None)]
        d = sims[0]
        d['t_ns'] = _Index(d['t_ns'], sims.clear)
        k.run(sims, run.steps, 0)
        assert d['done'] == run.steps and d['error'] == 0
    returned(cleared_by_index)

    def cleared_by_a_thread():
        sims = [run.loop_dict(None, kernels.block('Sums')) for _ in range(4)]
        stop = threading.Event()

        def clear():
            stop.wait(0.005)  # let run start its loop, then empty its list and dicts
            for d in list(sims):
                d.clear()
            sims.clear()
        t = threading.Thread(target=clear)
        t.start()
        try:
            k.run(sims, 20000, 0)  # the loop runs without the GIL
        finally:
            stop.set()
            t.join()
    out = run_forked(cleared_by_a_thread)
    assert out.clean, out.describe()


# -- 5. a block changed after it was checked ------------------------------------------------------
def test_a_block_changed_after_its_check_changes_nothing(runs):
    """__index__ of the second simulation's t_ns corrupts the first one's blocks after run
    copied them: the first still runs, and equals an undisturbed run bit for bit."""
    run = runs['planar']
    steps = run.steps
    obs_s, plant_s = run.observer._S.copy(), run.plant._S.copy()

    def loop():
        d = run.loop_dict(_records(steps, 3), None)
        d.update({key: d[key].copy() for key in ('plant_p', 'obs_p', 'ctrl_p')},
                 plant_s=plant_s.copy(), obs_s=obs_s.copy())
        return d

    def disturbed():
        first, second = loop(), loop()

        def corrupt():
            for key, name in (('plant_p', 'PlantP'), ('obs_p', 'ObsP'), ('ctrl_p', 'CtrlP')):
                first[key][kernels.offset(name, 'chain') + kernels.offset('Chain', 'n')] = 100
                first[key][kernels.offset(name, 'chain')
                           + kernels.offset('Chain', 'tip_parent')] = 50
            first['plant_p'][kernels.offset('PlantP', 'swing')] = 9
        second['t_ns'] = _Index(second['t_ns'], corrupt)
        k.run([first, second], steps, 0)
        clean = loop()
        k.run([clean], steps, 0)
        assert first['error'] == clean['error'] == 0
        for key in ('q', 'tau', 'tau_dis_hat'):
            assert np.array_equal(first[key], clean[key]), key
    returned(disturbed)

    # the object functions convert their scalars before they copy the blocks
    obs = run.observer
    P, S, q = obs._P.copy(), obs._S.copy(), np.zeros(3)
    n_at = kernels.offset('ObsP', 'chain') + kernels.offset('Chain', 'n')
    dt = _Index(1_000_000, lambda: P.__setitem__(n_at, 100))
    refused(lambda: k.obs_update(P, S, dt, q, q, q, np.empty(3)), 'joint count n')


# -- 6. casts, dt_ns and times ----------------------------------------------------------------------
def test_observer_refuses_a_step_that_is_not_positive(runs):
    obs = runs['planar'].observer
    P, q = obs._P, np.array([0.3, -1.2, -1.0])
    S = kernels.block('ObsS')
    out = np.empty(3)
    k.obs_update(P, S, 0, q, q * 0, q * 0, out)  # the first sample: dt_ns not used
    for dt in (0, -1, -2 ** 62 + 1):
        refused(lambda: k.obs_update(P, S.copy(), dt, q, q * 0, np.ones(3), np.empty(3)),
                'dt_ns must be > 0')
    refused(lambda: k.obs_update(P, kernels.block('ObsS'), -1, q, q, q, np.empty(3)),
            'dt_ns')
    refused(lambda: k.obs_update(P, S.copy(), 2 ** 63, q, q, q, np.empty(3)), 'dt_ns')
    returned(lambda: k.obs_update(P, S.copy(), 1_000_000, q, q * 0, q * 0, np.empty(3)))


def test_run_refuses_times_that_would_wrap(runs):
    run = runs['planar']
    base = run.loop_dict(None, kernels.block('Sums'))
    for key, value in (('t_ns', 2 ** 63 - 1), ('t_ns', 2 ** 62), ('t_ns', 2 ** 62 - 100),
                       ('dt_ns', 0), ('dt_ns', -1), ('obs_t_ns', -2 ** 63),
                       ('ref_start_ns', -2 ** 63), ('t_ns', 2 ** 64)):
        d = {**base, key: value}
        refused(lambda: k.run([d], 1000, 0), key)


def test_a_stopped_loop_says_why():
    """An observer sample not after the last (the loop's own check) stops the run with
    error 5, which the simulator names."""
    run = _Run.build(load_config(preset='tuned', overrides={'duration': 0.05}))
    d = run.loop_dict(None, kernels.block('Sums'))
    d['obs_t_ns'] = d['t_ns'] + 1
    kernels.run([d], 10, 0)
    assert d['error'] == 5 and d['done'] == 0
    with pytest.raises(InputError, match='observer sample is not after the last one'):
        run.sync(d)
