"""The committed sample bag stays readable and says what the README shows."""
from __future__ import annotations

from pathlib import Path

import numpy as np

SAMPLE = Path(__file__).resolve().parents[1] / 'bags' / 'sample_dig'


def test_sample_bag_analyzes_to_the_readme_figures():
    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.metrics import run_metrics

    s = load_run(SAMPLE)
    m = run_metrics(s.joint_names, s.q, s.q_d, s.tau_dis, s.tau_dis_hat)
    assert len(s.t) == 8500 and not s.meta['truncated']
    np.testing.assert_allclose(m.position_rms_rad, [7.618e-06, 2.232e-05, 4.078e-05],
                               rtol=1e-3)
    np.testing.assert_allclose(m.disturbance_rms_nm, [0.3342, 0.2802, 0.1455], rtol=1e-3)


def test_sample_bag_opens_with_the_independent_rosbags_reader():
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([SAMPLE], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        topics = {c.topic for c in r.connections}
        n = sum(1 for _ in r.messages())
    assert {'/joint_states', '/disturbance_estimate', '/effort_command'} <= topics
    assert n == 60180
