"""`backhoe-dob run`'s check of its own bag: a lockstep loop answers every state once, so a
bag short of the controller's commands or the observer's estimates has lost some."""
from __future__ import annotations

from types import SimpleNamespace

from backhoe_dob.commands.run import ANSWERS, answered, lost, unpublished
from backhoe_dob.core.config import load_config


class _Node:
    def resolve_topic_name(self, name: str) -> str:
        return '/rig/' + name


def _degradation(events=()):
    return SimpleNamespace(events=lambda: list(events))


def test_a_lockstep_bag_must_hold_an_answer_for_every_step():
    cfg = load_config(overrides={'duration': 2.0})
    topics = ['joint_states', *ANSWERS, 'disturbance_true']
    expect = answered(cfg, topics, _degradation())
    assert expect == {'effort_command': 2000, 'disturbance_estimate': 2000}
    recorder = SimpleNamespace(counts={'/rig/effort_command': 2003,
                                       '/rig/disturbance_estimate': 2000})
    assert lost(recorder, _Node(), expect) is None
    recorder.counts['/rig/effort_command'] = 67
    assert lost(recorder, _Node(), expect) == (
        'the bag lacks messages the loop sent: effort_command 67 of 2000 (the recorder fell '
        'behind and the writers ended first; docs/limits.md)')


def test_nothing_is_expected_where_answers_may_rightly_be_missing():
    lockstep = load_config(overrides={'duration': 2.0})
    # realtime skips a late answer; a node restarted missed the steps it was gone; a topic
    # not recorded is not counted
    assert answered(lockstep.replace(mode='realtime'), list(ANSWERS), _degradation()) == {}
    assert answered(lockstep, list(ANSWERS), _degradation([(1.0, 'observer exited')])) == {}
    assert answered(lockstep, ['joint_states', 'effort_command'], _degradation()) == {
        'effort_command': 2000}


def test_the_lockstep_observer_reads_the_plants_streams_as_deep_as_they_are_written():
    """Without the DOB the lockstep loop does not wait for the observer, which can fall
    behind the plant: its reader must keep every state the writer keeps, or it skips
    states, and the bag then rightly lacks their estimates (a 100-deep reader lost 57 and
    302 of 2,000 in 2 of 6 `run --no-dob --duration 2`, which the check above caught)."""
    from backhoe_dob.nodes.ros_util import topic_qos

    for name in ('joint_states', 'chamber_pressures'):
        written = topic_qos(name, writer=True, mode='lockstep').depth
        assert topic_qos(name, node='observer_node', mode='lockstep').depth == written
        # in realtime a state that late is of no use to anyone: the reader stays shallow
        assert topic_qos(name, node='observer_node', mode='realtime').depth < written


def test_a_realtime_bag_short_of_the_plants_steps_says_the_machine_fell_behind():
    """Late ticks run their steps at once and publish the last state: more than 1 % of the
    steps without a state is a degraded event at the first gap; lockstep never is."""
    import numpy as np
    cfg = load_config(overrides={'duration': 2.0}).replace(mode='realtime')
    every = np.arange(2000) * 1e-3
    assert unpublished(cfg, every) is None
    few = np.delete(every, np.arange(500, 515))  # 15 of 2000 steps: under 1 %
    assert unpublished(cfg, few) is None
    late = np.r_[every[:700], every[700::4]]  # from 0.7 s one state in four
    event = unpublished(cfg, late)
    assert event == {'what': 'plant_node: 972 of 1997 steps without a state (late ticks '
                             'caught up: this machine did not hold 1000 Hz; '
                             'docs/realtime.md)', 'sim_time': 0.7}
    assert unpublished(cfg.replace(mode='lockstep'), late) is None
    assert unpublished(cfg, late[:1]) is None
