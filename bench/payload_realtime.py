"""Realtime weighing (issue 23): one tare and three loaded swings of different carry pose,
swing angle and swing time, weighed by the four node processes at 1 kHz in realtime at
``realtime_priority`` 50 — the figures docs/payload.md gives for lockstep, measured where
cycles can be late, held or lost.

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        .venv/bin/python bench/payload_realtime.py [--priority 50] [--repeat 2] [--json F]

Each row is one ``backhoe-dob run --mode realtime --bag`` of the tests' varied cycle
(``test/nodes/test_weigh_lockstep.py``'s, to the end of the third loaded swing), read back
with ``analyze`` (the ``payload_weight`` messages against the plant's ``payload_true``),
next to ``simulate``'s weighing of the same configuration (what lockstep gives, bit for
bit). Cases: exact (``dig-swing-dump``) and mismatch (``dig-swing-dump-mismatch``: 10 %
light links, encoder noise). Goal: |error| <= 1 % exact, <= 3 % mismatch. Prints the load
average before and after each run.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from backhoe_dob.analysis import analyze_bag, payload_cycles  # noqa: E402
from backhoe_dob.core.build import make_cycle, make_nominal_model  # noqa: E402
from backhoe_dob.core.config import load_config  # noqa: E402
from backhoe_dob.core.control.payload import weigh_run, weighing_table  # noqa: E402
from backhoe_dob.core.sim.simulator import simulate  # noqa: E402
from test.core.test_payload_motion import VARIED  # noqa: E402

CASES = {'exact': ('dig-swing-dump', 1.0), 'mismatch + noise': ('dig-swing-dump-mismatch', 3.0)}


def _end_of_third_swing(cfg) -> float:
    swings = [p for p in make_cycle(cfg, make_nominal_model(cfg)).phases
              if p.name == 'swing-out']
    return round(swings[2].end + 0.3, 3)


def _offline(cfg, duration: float) -> list[dict]:
    off = simulate(cfg.replace(duration=duration))
    est, _ = weigh_run(cfg, make_nominal_model(cfg), off.t, off.q, off.v, off.tau_dis_hat)
    return weighing_table(est.weighings, lambda t: off.payload[int(round(t * 1e-6))],
                          est.tare_model)


def _realtime(preset: str, duration: float, priority: int, domain: int, bag: Path) -> dict:
    sets = [a for k, v in VARIED.items() for a in ('--set', f'{k}={json.dumps(v)}')]
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'PYTHONPATH': str(REPO_ROOT)}
    load0 = os.getloadavg()[0]
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--mode', 'realtime',
                        '--preset', preset, *sets, '--set', f'realtime_priority={priority}',
                        '--set', 'check_velocity_limits=false',  # the tests' fast tare swing
                        '--duration', str(duration), '--bag', str(bag), '--json'],
                       env=env, cwd=REPO_ROOT, capture_output=True, text=True,
                       timeout=20 * duration + 120)
    if r.returncode != 0:
        raise SystemExit(f'run failed ({r.returncode}): {r.stderr.strip()[-400:]}')
    summary = json.loads(r.stdout)
    return {'cycles': payload_cycles(analyze_bag(bag)), 'load': (load0, os.getloadavg()[0]),
            'degraded': [e['what'] for e in summary.get('degraded', [])]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--priority', type=int, default=50)
    p.add_argument('--repeat', type=int, default=1, help='realtime runs per case')
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 131))
    p.add_argument('--json', metavar='FILE')
    args = p.parse_args()
    out = {}
    print(f'{"case":18} {"run":12} {"cycle":>5} {"estimated kg":>12} {"true kg":>8} '
          f'{"error %":>8} {"1-σ kg":>7}  load')
    with tempfile.TemporaryDirectory() as tmp:
        for case, (preset, goal) in CASES.items():
            cfg = load_config(preset=preset, overrides=VARIED)
            duration = _end_of_third_swing(cfg)
            rows = {'lockstep': {'cycles': _offline(cfg, duration), 'load': None}}
            for k in range(args.repeat):
                rows[f'realtime {k + 1}'] = _realtime(preset, duration, args.priority,
                                                       args.domain, Path(tmp) / f'{case}{k}')
            for name, row in rows.items():
                load = '' if row['load'] is None else '{:.1f}-{:.1f}'.format(*row['load'])
                for c in row['cycles']:
                    err = c['error_pct']
                    flag = '' if err is not None and abs(err) <= goal else '  > goal'
                    print(f'{case:18} {name:12} {c["cycle"]:>5} {c["estimated_kg"]:12.2f} '
                          f'{c["true_kg"]:8.2f} {err:+8.3f} {c["std_kg"]:7.2f}  {load}{flag}')
                if row.get('degraded'):
                    print(f'{"":18} {name:12} degraded: {"; ".join(row["degraded"])}')
            out[case] = {'goal_pct': goal, 'duration': duration, **rows}
    print(f'\n{os.cpu_count()} CPUs; rerun: bench/payload_realtime.py --priority '
          f'{args.priority} --repeat {args.repeat}')
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == '__main__':
    sys.exit(main())
