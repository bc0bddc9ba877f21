"""The JS tier: the gateway and our bags through the JavaScript libraries the Foxglove and
Lichtblick apps themselves use (``package.json`` here pins them: ``@foxglove/ws-protocol``,
``@foxglove/rosmsg2-serialization``, ``@foxglove/rosmsg``, ``@mcap/core``, ``@mcap/support``,
``ws``).  What passes here opens in the app.

The packages are installed by ``npm ci`` from ``package.json`` + ``package-lock.json`` into a
cache folder (``$BACKHOE_JS_CACHE``, default ``~/.cache/backhoe_dob/js-<hash of the two
files>``; never in the tree), once per lock.  Skipped, with the reason, where ``node`` or
``npm`` is absent or the registry cannot be reached, so ``make test`` passes without them.

- ``gateway.mjs``: a live realtime graph with the gateway — every subprotocol, CDR channels
  decoded, parameters, services, assets, clock, connection graph, client publishing and
  refusals (see the script's header).
- ``bags.mjs``: every kind of bag the suite writes, opened with ``McapIndexedReader`` (CRCs
  checked) and every message decoded from the file's own schema; counts against the Statistics
  record and ``metadata.yaml``; log times and header stamps monotonic per topic.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE.parent))

NODE = shutil.which('node')
LAYOUT = ROOT / 'config' / 'foxglove' / 'backhoe_dob.json'
#: Topics of the layout that a bag does not hold: the user script's output, the gateway's
#: /tf (the model's frames), the teleop command and state (a live operator's).
LIVE_ONLY = {'/studio_script/tracking_error', '/tf', '/teleop/bucket_twist', '/teleop/status'}
NPM = shutil.which('npm')


def _cache_dir() -> Path:
    digest = hashlib.sha256((HERE / 'package.json').read_bytes() +
                            (HERE / 'package-lock.json').read_bytes()).hexdigest()[:12]
    base = os.environ.get('BACKHOE_JS_CACHE')
    return Path(base) if base else Path.home() / '.cache' / 'backhoe_dob' / f'js-{digest}'


@pytest.fixture(scope='session')
def js_dir() -> Path:
    """A folder with the pinned packages installed and the tier's scripts beside them."""
    if NODE is None or NPM is None:
        pytest.skip('node and npm are needed for the JS tier (apt-get install nodejs npm)')
    target = _cache_dir()
    stamp = target / '.installed'
    if not stamp.exists():
        target.mkdir(parents=True, exist_ok=True)
        for name in ('package.json', 'package-lock.json'):
            shutil.copy(HERE / name, target / name)
        try:
            done = subprocess.run([NPM, 'ci', '--ignore-scripts', '--no-audit', '--no-fund'],
                                  cwd=target, capture_output=True, text=True, timeout=600)
        except subprocess.TimeoutExpired:
            pytest.skip('npm ci took over 10 min (is the npm registry reachable?)')
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
            pytest.skip(f'npm ci failed (registry unreachable?): {" | ".join(tail)}')
        stamp.touch()
    for script in HERE.glob('*.mjs'):  # ESM resolves packages from the script's folder
        shutil.copy(script, target / script.name)
    return target


def run_js(js_dir: Path, script: str, *args: str, timeout: float = 300) -> dict:
    done = subprocess.run([NODE, str(js_dir / script), *args], cwd=js_dir, capture_output=True,
                          text=True, timeout=timeout)
    try:
        report = json.loads(done.stdout)
    except ValueError:
        report = None
    assert done.returncode == 0 and report is not None, \
        f'{script} failed ({done.returncode}):\n{done.stderr[-4000:]}\n{done.stdout[-2000:]}'
    return report


# -- bags --------------------------------------------------------------------------------------
def _simulate(path: Path, *extra: str) -> Path:
    subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'simulate', '--duration', '2',
                    '--bag', str(path), *extra], check=True, capture_output=True, timeout=600,
                   cwd=ROOT)
    return path


@pytest.fixture(scope='module')
def bags(tmp_path_factory) -> dict[str, Path]:
    """One bag of each kind the suite writes: simulate (none, zstd, lz4, split by duration and
    by size) and a ``run`` over DDS (lockstep) and one realtime."""
    base = tmp_path_factory.mktemp('bags')
    out = {
        'simulate': _simulate(base / 'sim'),
        'zstd': _simulate(base / 'zstd', '--set', 'compression=zstd'),
        'lz4': _simulate(base / 'lz4', '--set', 'compression=lz4'),
        'split_duration': _simulate(base / 'dur', '--set', 'max_bag_duration=0.5'),
        'split_size': _simulate(base / 'size', '--set', 'max_bag_size=200000'),
    }
    return out


def _run(path: Path, *extra: str) -> Path:
    """``backhoe-dob run`` (the four nodes and the recorder over DDS, with the haptic
    bridge) on a domain of this test process's block."""
    from rosproc import allocate_domain_id, ros_env
    subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--duration', '3',
                    '--haptic', '--bag', str(path), *extra], check=True, capture_output=True,
                   timeout=900, cwd=ROOT, env=ros_env(allocate_domain_id()))
    return path


@pytest.fixture(scope='module')
def run_bags(tmp_path_factory) -> dict[str, Path]:
    """A lockstep and a realtime ``run`` bag, and a killed writer's bag after ``reindex``."""
    sys.path.insert(0, str(ROOT / 'test' / 'bag'))
    from test_crash import run_and_kill
    base = tmp_path_factory.mktemp('runs')
    killed, _ = run_and_kill(base, paced=False, at_least=3000)
    subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'reindex', str(killed)],
                   check=True, capture_output=True, timeout=300, cwd=ROOT)
    return {'lockstep': _run(base / 'lockstep'),
            'realtime': _run(base / 'realtime', '--mode', 'realtime'),
            'killed_reindexed': killed}


def _check_bag_report(name: str, path: Path, files: list[dict]) -> None:
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert [f['file'] for f in files] == meta['relative_file_paths'], name
    totals: dict[str, int] = {}
    for f in files:
        assert f['problems'] == [], (name, f['file'], f['problems'][:5])
        assert f['counts'] == f['statistics'], (name, f['file'])
        assert f['decoded'] == f['messages'] > 0, (name, f['file'])
        for topic, n in f['counts'].items():
            totals[topic] = totals.get(topic, 0) + n
    want = {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']}
    assert totals == {k: v for k, v in want.items() if v}, name


@pytest.mark.timeout(900)  # npm ci on first use, five simulate runs
def test_every_kind_of_simulate_bag_opens_and_decodes_with_mcap_core(js_dir, bags):
    report = run_js(js_dir, 'bags.mjs', *(str(p) for p in bags.values()))
    for (name, path), entry in zip(bags.items(), report['bags']):
        _check_bag_report(name, path, entry['files'])
    limit = 200_000
    assert all(f['size'] <= limit for f in report['bags'][-1]['files']), \
        [f['size'] for f in report['bags'][-1]['files']]


@pytest.mark.timeout(1800)  # two runs over DDS on a loaded 2-core machine
def test_run_bags_open_decode_and_every_stamp_is_monotonic(js_dir, run_bags):
    """Goal of issue 24: stamps monotonic on every topic of every bag, over a lockstep and a
    realtime run (with the haptic bridge), and a killed bag after reindex opens whole.
    ``diagnostics`` is kept in order per reporting node (each message is one node's)."""
    report = run_js(js_dir, 'bags.mjs', *(str(p) for p in run_bags.values()))
    for (name, path), entry in zip(run_bags.items(), report['bags']):
        _check_bag_report(name, path, entry['files'])
        for f in entry['files']:
            assert f['topics_back'] == {}, (name, f['file'], f['topics_back'])
            assert f['stamps_back'] == {}, (name, f['file'], f['stamps_back'])
            if name != 'killed_reindexed':
                assert f['counts'].get('/haptic/force_feedback', 0) > 500, (name, f['counts'])
    # the shipped layout on the lockstep bag: its topics are there, its script runs
    layout = run_js(js_dir, 'layout.mjs', str(LAYOUT), str(run_bags['lockstep']))
    recorded = set(layout['bag_topics'])
    assert set(layout['topics']) - recorded <= LIVE_ONLY, set(layout['topics']) - recorded
    script = layout['script']
    assert script['diagnostics'] == [] and script['non_finite'] == 0, script
    assert script['outputs'] == report['bags'][0]['files'][0]['counts']['/joint_states']
    assert script['first']['name'] == ['boom', 'stick', 'bucket']
    assert script['max_abs_error'] < 0.01, script  # lockstep CTC + DOB: ~1e-5 rad RMS


# -- the gateway ---------------------------------------------------------------------------
@pytest.mark.timeout(900)
def test_the_gateway_with_the_apps_own_libraries(js_dir, ros_procs, tmp_path):
    """A lockstep graph (cycle mode; lockstep, so a loaded machine slows it rather than
    making the realtime plant hold) and the gateway; gateway.mjs checks it all."""
    mode = ['-p', 'mode:=lockstep']
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args', *mode,
                           name='trajectory')
    ctrl = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args', *mode,
                                  name='controller')
    ros_procs.start_module('backhoe_dob.nodes.observer_node', '--ros-args', *mode,
                           name='observer')
    ros_procs.start_module('backhoe_dob.nodes.haptic_bridge_node', '--ros-args', *mode,
                           name='haptic')
    gw = ros_procs.start_module('backhoe_dob.nodes.frontend_node', '--ros-args', *mode,
                                '-p', 'frontend.port:=0', '-p', 'frontend.http_port:=-1',
                                name='frontend')
    m = gw.wait_for_line(r'frontend ready: ws://127\.0\.0\.1:(\d+)', stream='any', timeout=60)
    ctrl.wait_for_line('reference received', stream='any', timeout=60)
    ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', *mode,
                           '-p', 'duration:=600.0', name='plant')
    bag = _simulate(tmp_path / 'bag')
    t0 = time.monotonic()
    report = run_js(js_dir, 'gateway.mjs', f'ws://127.0.0.1:{m.group(1)}', str(bag),
                    timeout=240)
    print(f'gateway.mjs: {time.monotonic() - t0:.1f} s, '
          f'{sum(c["ok"] for c in report["checks"])} checks')
    assert report['failures'] == []
    assert gw.returncode is None
    # the shipped layout: every topic it names is a channel of the gateway, every service too
    layout = json.loads(LAYOUT.read_text())
    named = set()
    for cfg in layout['configById'].values():
        named |= {p['value'].split('.')[0] for p in cfg.get('paths', [])}
        named |= set(cfg.get('topics', {})) | {cfg[k] for k in ('topicPath', 'topic') if k in cfg}
        if 'serviceName' in cfg:
            assert cfg['serviceName'] in report['services'], cfg['serviceName']
    named.discard('/studio_script/tracking_error')  # the layout's own script makes it
    assert named - {'/teleop/bucket_twist'} <= set(report['channels']), \
        named - set(report['channels'])
    assert set(layout['userNodes']['backhoe-tracking-error']['sourceCode'].split('"')) >= {
        '/reference_trajectory', '/joint_states'}
    log = gw.output()
    for bad in ('Traceback', 'exception was never retrieved', 'Broken pipe',
                'Error sending message'):
        assert bad not in log, (bad, log[-3000:])
