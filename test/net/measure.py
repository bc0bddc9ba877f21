"""What a realtime run across hosts did around a link fault, read from its bag.

Used by ``test_realtime_across_hosts.py`` and ``bench/bench_net.py``.  The bag is recorded
on the plant's host (``machine``), so its log times are that host's receive times: a state
is logged as the plant publishes it (loopback), a command when it has come back over the
link.  Fault times are given in the same clock (``time.time_ns()`` of the process that cut
the link, on the same kernel).

Definitions (all in wall time on the machine):

- *held*: a state taken in hydraulic hold (every velocity exactly zero after t = 0, see
  `test.faults.held_states`);
- *loop back*: the first state after the link returned that is not held (a fresh command
  reached the plant);
- *error back*: from when on (up to 2 s after the loop is back) the tracking error
  |q - q_d| stays within twice the largest error before the cut (per joint, plus 0.1 mrad);
- *command gap*: the longest time between two commands arriving at the machine.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..faults import decode_states, held_states, reference_sampler, tracking_error


def bag_rows(bag: Path, topic: str) -> list[tuple[int, bytes]]:
    """``(log time ns, CDR bytes)`` of every message of `topic`."""
    from backhoe_dob.bag.reader import open_bag

    with open_bag(bag) as b:
        return [(log, bytes(data)) for _, _, log, data in b.messages(topic)]


def _first_stamp_rows(recv, arr):
    """One row per distinct stamp (its first arrival): (stamps, receive ns, row index)."""
    stamps, first = np.unique(arr.stamp_ns, return_index=True)
    return stamps, recv[first], first


def _quiet(stamps: np.ndarray, held: np.ndarray, settle_s: float) -> np.ndarray:
    """States neither held nor within `settle_s` of sim time after a hold."""
    quiet = ~held
    for t in stamps[held].tolist():
        quiet &= ~((stamps >= t) & (stamps <= t + settle_s * 1e9))
    return quiet


def fault_metrics(bag: Path, cut_ns: int, restore_ns: int, restored_ns: int | None = None,
                  settle_s: float = 0.5, after_s: float = 1.5, hold_margin_s: float = 0.25
                  ) -> dict:
    """Holds, gaps, errors and recovery around one cut (wall ns, machine clock): the link
    was surely down from `cut_ns` (the cut command had returned) to `restore_ns` (the
    restore command began), and up again from `restored_ns` (it had returned).

    Errors are compared on *quiet* states (not held, and `settle_s` of sim time past any
    hold): before the cut, against those from `after_s` of sim time after the loop is back
    (the reference paused for the hold as the controller's did: ``tracking_error`` with the
    commands, which say which states it answered), so a hold from
    a CPU stall on a loaded machine elsewhere in the run does not count as the cut's.
    ``held_during_cut`` is the fraction of states held from `hold_margin_s` after the cut
    (command_timeout, 50 ms, plus room for a late tick on a loaded machine) to its end.
    """
    restored_ns = restore_ns if restored_ns is None else restored_ns
    s_recv, states = decode_states(bag_rows(bag, 'joint_states'))
    _, cmds = decode_states(bag_rows(bag, 'effort_command'))
    c_recv = np.array([r[0] for r in bag_rows(bag, 'effort_command')], dtype=np.int64)
    _, est = decode_states(bag_rows(bag, 'disturbance_estimate'))
    _, true = decode_states(bag_rows(bag, 'disturbance_true'))
    sampler, start = reference_sampler(bag_rows(bag, 'reference_trajectory'))

    stamps, first = np.unique(states.stamp_ns, return_index=True)
    recv = s_recv[first]
    held = held_states(states)[first]
    quiet = _quiet(stamps, held, settle_s)
    during = (recv >= cut_ns + hold_margin_s * 1e9) & (recv <= restore_ns)
    after = recv > restored_ns
    out: dict = {'states': int(len(stamps)), 'commands': int(len(cmds)),
                 'cut_s': round((restore_ns - cut_ns) * 1e-9, 3)}
    out['held_during_cut'] = float(held[during].mean()) if during.any() else float('nan')
    hold_start = np.flatnonzero(held & (recv >= cut_ns))
    out['hold_after_cut_s'] = (float(recv[hold_start[0]] - cut_ns) * 1e-9 if len(hold_start)
                               else float('nan'))
    back = np.flatnonzero(after & ~held)
    out['loop_back_s'] = float(recv[back[0]] - restored_ns) * 1e-9 if len(back) else np.nan
    back_stamp = stamps[back[0]] if len(back) else np.iinfo(np.int64).max
    out['held_states_later'] = int((held & (stamps > back_stamp)).sum())
    # commands: finite, within limits, and the longest silence at the machine
    out['nonfinite_commands'] = int((~np.isfinite(cmds.effort)).any(axis=1).sum())
    out['max_abs_command'] = np.abs(cmds.effort).max(axis=0).round(1).tolist()
    c_sorted = np.sort(c_recv)
    out['command_gap_s'] = (round(float(np.diff(c_sorted).max()) * 1e-9, 3)
                            if len(c_sorted) > 1 else 0.0)
    # tracking error: before the cut (quiet), its peak after, when it is back, and after
    cut_stamp = stamps[recv < cut_ns].max()
    err = np.abs(tracking_error(states, sampler, start, 0.0, stamps[-1] * 1e-9,
                                commands=cmds))
    pre = quiet & (stamps > 0.3e9) & (stamps < cut_stamp)
    post = quiet & (stamps > back_stamp + after_s * 1e9)
    envelope = 2 * err[pre].max(axis=0) + 1e-4
    out['err_p99_before_mrad'] = (np.percentile(err[pre], 99, axis=0) * 1e3).round(4).tolist()
    out['err_p99_after_mrad'] = (np.percentile(err[post], 99, axis=0) * 1e3).round(4).tolist() \
        if post.any() else [np.nan] * err.shape[1]
    out['err_peak_mrad'] = (err[stamps >= cut_stamp].max(axis=0) * 1e3).round(2).tolist()
    bad = np.flatnonzero(np.any(err > envelope, axis=1) & (stamps >= cut_stamp)
                         & (stamps <= back_stamp + 2e9))
    out['error_back_s'] = (float(recv[bad[-1] + 1] - restored_ns) * 1e-9
                           if len(bad) and bad[-1] + 1 < len(recv) else
                           (0.0 if not len(bad) else np.nan))
    # disturbance estimate against the truth, by stamp, on the same quiet windows
    common, ie, it = np.intersect1d(est.stamp_ns, true.stamp_ns, return_indices=True)
    e_err = np.abs(est.effort[ie] - true.effort[it])
    q_common = quiet[np.searchsorted(stamps, common).clip(0, len(stamps) - 1)]
    e_pre = q_common & (common > 0.3e9) & (common < cut_stamp)
    e_post = q_common & (common > back_stamp + after_s * 1e9)
    out['est_err_p99_before_nm'] = np.percentile(e_err[e_pre], 99, axis=0).round(3).tolist()
    out['est_err_p99_after_nm'] = (np.percentile(e_err[e_post], 99, axis=0).round(3).tolist()
                                   if e_post.any() else [np.nan] * e_err.shape[1])
    out['est_err_peak_nm'] = e_err[common >= cut_stamp].max(axis=0).round(2).tolist()
    out['tau_dis_peak_after_nm'] = (np.abs(true.effort[it][e_post]).max(axis=0).round(2)
                                    .tolist() if e_post.any() else [np.nan] * e_err.shape[1])
    out['sim_after_back_s'] = float(stamps[-1] - back_stamp) * 1e-9 if len(back) else 0.0
    out['quiet_after'] = int(post.sum())
    # sim time those quiet states cover: a late realtime tick publishes one state for
    # several periods, so a count of states undercounts a loaded machine's good run
    out['quiet_after_s'] = round(float(np.diff(stamps)[post[1:] & post[:-1]].sum()) * 1e-9,
                                 4)
    return out
