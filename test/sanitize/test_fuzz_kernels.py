"""The sanitize tier: a bounded fuzz of every entry point of the compiled kernels.

``make sanitize`` builds the extension with ``-fsanitize=address,undefined`` into
``build/sanitize/``, points ``BACKHOE_DOB_KERNELS`` at it, preloads libasan and runs
``test/core`` and this module.  Marked ``sanitize``: not in the default run (pytest.ini).

The world (real blocks, mid-dig, of the planar, full and payload chains and the planar one
on hydraulic actuation; each with hydraulic blocks) is made here through the Python layer;
the cases run in ``fuzz_kernels.py`` subprocesses that import only numpy and the kernels
and fork once per case (see that module for what they do).
``BACKHOE_FUZZ_CASES`` (default 8000: every systematic case, ~7,500, the rest random),
``BACKHOE_FUZZ_SEED`` (20) and ``BACKHOE_FUZZ_JOBS`` (2 processes) set the size, the seed
and the parallelism.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import pytest

from backhoe_dob.core.model import kernels

from ..conftest import FULL_CHAIN
from . import fuzz_kernels

#: the fuzz is one fixture; on a loaded machine it outlasts pytest.ini's 300 s per test
pytestmark = [pytest.mark.sanitize, pytest.mark.timeout(3600)]

CASES = int(os.environ.get('BACKHOE_FUZZ_CASES', '8000'))
SEED = int(os.environ.get('BACKHOE_FUZZ_SEED', '20'))
JOBS = int(os.environ.get('BACKHOE_FUZZ_JOBS', '2'))
#: (preset, overrides, steps run before the blocks are taken: mid-dig; payload in the bucket)
VARIANTS = {'planar': ('tuned', {}, 3000), 'full': ('tuned', FULL_CHAIN, 3000),
            'payload': ('dig-swing-dump', {}, 12000),
            'hydraulic': ('tuned', {'actuation': 'hydraulic'}, 3000)}
#: transducers with every error on: the hydraulic blocks take the reading's branches
TRANSDUCERS = {'hydraulics.pressure_noise': 25e3, 'hydraulics.pressure_offset': 62.5e3,
               'hydraulics.pressure_quantization': 6.1e3}


def _blocks(run) -> dict[str, np.ndarray]:
    plant, obs, ctrl, smp = run.plant, run.observer, run.controller, run.sampler
    out = {'chain': plant.model.kernels.chain, 'plant_p': plant._P,
           'plant_s': plant._S, 'obs_p': obs._P, 'obs_s': obs._S, 'ctrl_p': ctrl._P,
           'knots': smp.t, 'K': smp._Kflat, 'p_first': smp._first,
           'p_last': smp._last, 'n': plant.model.nv, 't_ns': plant.t_ns,
           'dt_ns': plant.dt_ns, 'obs_t_ns': obs._t_ns}
    if run.inner is not None:
        out.update({'hyd_p': plant.hydraulics.kernels.block, 'hyd_plant_p': plant._H,
                    'hyd_s': plant._X, 'force_p': run.inner._F, 'force_s': run.inner._FS})
    return out


def _run_for(preset: str, overrides: dict, steps: int):
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import _Run

    run = _Run.build(load_config(preset=preset, overrides=overrides))
    d = run.loop_dict(None, kernels.block('Sums'))
    kernels.run([d], steps, 0)
    run.sync(d)
    return run


def build_world(path: Path) -> None:
    """The fuzz's valid blocks, made as the objects make them, after a part of the cycle;
    every variant has hydraulic blocks too (from the same cycle on hydraulic actuation),
    for the hydraulic entry points."""
    out: dict[str, np.ndarray] = {}
    for v, (preset, overrides, steps) in VARIANTS.items():
        blocks = _blocks(_run_for(preset, overrides, steps))
        if 'hyd_p' not in blocks:
            hyd = _blocks(_run_for(preset, {**overrides, 'actuation': 'hydraulic',
                                            **TRANSDUCERS}, steps))
            blocks.update({k: hyd[k] for k in ('hyd_p', 'hyd_plant_p', 'hyd_s', 'force_p',
                                                'force_s')})
        out.update({f'{v}.{key}': np.asarray(a) for key, a in blocks.items()})
    np.savez(path, **out)


@pytest.fixture(scope='module')
def fuzz(tmp_path_factory, pytestconfig) -> dict:
    """Every case's outcome (the fuzz runs once per session, in JOBS processes)."""
    if not kernels.available():
        pytest.fail(kernels.UNAVAILABLE)
    world = tmp_path_factory.mktemp('fuzz') / 'world.npz'
    build_world(world)
    cmd = [sys.executable, str(Path(fuzz_kernels.__file__)), str(world), '--cases',
           str(CASES), '--seed', str(SEED)]
    start = time.perf_counter()
    env = dict(os.environ)
    asan = env.get('ASAN_OPTIONS', '')
    if 'quarantine_size_mb' not in asan:
        # ASan keeps freed memory (256 MB by default) in quarantine to see use-after-free;
        # a fork copies the parent's page tables, so a full quarantine made every case's
        # fork 2-3x dearer.  One call frees far less than 16 MB.
        env['ASAN_OPTIONS'] = (asan + ':' if asan else '') + 'quarantine_size_mb=16'
    outs = [world.with_name(f'shard{i}.jsonl') for i in range(JOBS)]
    procs = [subprocess.Popen(cmd + ['--shard', f'{i}/{JOBS}', '--out', str(outs[i])],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              env=env) for i in range(JOBS)]
    heads, results, tails = [], [], []
    try:
        for p, path in zip(procs, outs):
            _, err = p.communicate(timeout=3600)
            assert p.returncode == 0, f'fuzz process failed ({p.returncode}): {err[-3000:]}'
            lines = [json.loads(line) for line in path.read_text().splitlines()
                     if line.strip()]
            heads.append(lines[0])
            tails.append(lines[-1])
            results += lines[1:-1]
    finally:
        for p in procs:  # a timeout or a failure must not leave them running
            if p.poll() is None:
                p.kill()
                p.wait()
    seconds = time.perf_counter() - start
    summary = {'cases': len(results), 'seconds': round(seconds, 1), 'jobs': JOBS,
               'seed': SEED, 'load': os.getloadavg(), 'module': heads[0]['module'],
               'asan': heads[0]['asan'], 'ubsan': heads[0]['ubsan'],
               'unclean': sum(not r['clean'] for r in results),
               'unmet': sum(not r['met'] for r in results)}
    reporter = pytestconfig.pluginmanager.get_plugin('terminalreporter')
    capture = pytestconfig.pluginmanager.get_plugin('capturemanager')
    if reporter is not None and capture is not None:
        with capture.global_and_fixture_disabled():
            reporter.write_line(f'\nfuzz: {json.dumps(summary)}')
    return {'heads': heads, 'results': results, 'tails': tails, 'summary': summary}


def test_every_entry_point_is_fuzzed():
    """The fuzz's list is the extension's (a new kernel must be added to the fuzz)."""
    k = kernels._k
    public = {name for name in dir(k) if not name.startswith('_')
              and callable(getattr(k, name)) and not isinstance(getattr(k, name), type)}
    assert public == set(fuzz_kernels.ENTRIES)


def test_the_fuzz_ran_on_the_build_it_was_given(fuzz):
    """Under make sanitize: the sanitized extension, with ASan and UBSan loaded."""
    path = os.environ.get(kernels.ENV)
    for head in fuzz['heads']:
        if path:
            assert os.path.realpath(head['module']) == os.path.realpath(path)
        if 'libasan' in os.environ.get('LD_PRELOAD', ''):
            assert head['asan'] and head['ubsan'], head
    assert sum(t['done'] for t in fuzz['tails']) == len(fuzz['results'])
    assert len(fuzz['results']) >= min(CASES, 1000)


@pytest.mark.parametrize('entry', fuzz_kernels.ENTRIES)
def test_no_case_crashes_or_is_accepted_when_it_must_be_refused(fuzz, entry):
    """Every case ended normally with no sanitizer report, and met its expectation (a bad
    index, count, size, time or buffer refused with KernelInputError; a valid call run)."""
    mine = [r for r in fuzz['results'] if r['entry'] == entry]
    assert len(mine) >= 20
    assert any(r['label'] == 'valid' and r['met'] for r in mine)
    bad = [r for r in mine if not r['met']]
    lines = [f"#{r['id']} {r['variant']} {r['label']}: expected {r['expect']}, "
             f"{r['status']} {r['exc_type']} {r['message'][:120]!r} {r['report']}"
             + (f"\n{r.get('stderr', '')[-1500:]}" if not r['clean'] else '')
             for r in bad[:15]]
    assert not bad, f'{len(bad)} of {len(mine)} cases:\n' + '\n'.join(lines)
