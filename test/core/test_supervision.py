

def test_the_plan_clock_takes_the_holds_out_of_the_plans_time():
    from backhoe_dob.core.control.supervision import PlanClock

    ms = 1_000_000
    c = PlanClock(hold_delay_ns=50 * ms)
    assert c.update(0, True) == 0 and c.update(2 * ms, True) == 2 * ms  # before a command
    c.commanded(2 * ms)
    assert c.update(4 * ms, False) == 4 * ms
    c.commanded(4 * ms)
    # commands lost on the way, states marked held one by one: each period is paused
    for t in (6, 8):
        assert c.update(t * ms, True) == 4 * ms
        c.commanded(t * ms)
    assert c.update(10 * ms, False) == 6 * ms
    c.commanded(10 * ms)
    # a 400 ms stall seen in two pieces: the last command ran on for 50 ms, 350 are paused
    assert c.update(110 * ms, True) == 56 * ms
    assert c.update(410 * ms, True) == 56 * ms
    assert c.paused_ns == 354 * ms
    c.commanded(410 * ms)
    assert c.update(5 * ms, True) == 5 * ms - c.paused_ns  # a stream that restarted: no pause
    off = PlanClock(enabled=False)
    off.commanded(0)
    assert [off.update(t, True) for t in (0, 5, 500)] == [0, 5, 500]


def test_a_gap_the_controller_could_not_command_pauses_the_plan_marked_or_not():
    """After a link cut the first state through may be unmarked (commands the link kept
    released the hold first): the gap itself tells the controller it could not command."""
    from backhoe_dob.core.control.supervision import PlanClock

    ms = 1_000_000
    c = PlanClock(hold_delay_ns=50 * ms)
    c.update(1000 * ms, False)
    c.commanded(1000 * ms)
    assert c.update(1004 * ms, False) == 1004 * ms      # a skipped state or two: no pause
    c.commanded(1004 * ms)
    assert c.update(1592 * ms, False) == 1054 * ms      # 588 ms unseen: 538 held
