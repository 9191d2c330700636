"""`multicam-drive bench`'s pure helpers: pairing cmd_vels with the triples they answer, and
CPU time per triple."""
from __future__ import annotations

import os

import pytest

from multicam_drive.tools.bench_graph import cpu_per_triple, cpu_seconds, pair_commands


def test_timer_commands_do_not_shift_the_pairing():
    sent = {10: 0.000, 20: 0.010, 30: 0.020}
    inds = [(10, 0.008), (20, 0.019), (30, 0.031)]
    # a watchdog command at 0.0085 (after ind 10's answer) and one before any indicators
    cmds = [0.001, 0.0082, 0.0085, 0.0195, 0.0312]
    got = pair_commands(inds, cmds, sent)
    assert got == pytest.approx({10: 0.0082, 20: 0.0095, 30: 0.0112})
    # counting would have paired triple 30 with the watchdog command and an earlier time


def test_a_command_taken_just_before_its_indicators_still_answers_it():
    # lock-step: both messages were waiting; the probe took the cmd_vel 0.3 ms first. The
    # next cmd_vel (a watchdog zero 1 s later) must not count as the answer.
    sent = {10: 0.0}
    assert pair_commands([(10, 0.0083)], [0.0080, 1.0080], sent) == pytest.approx({10: 0.008})
    # a command from before the triple was published answers nothing
    assert pair_commands([(10, 0.0003)], [-0.0001, 0.002], sent) == pytest.approx({10: 0.002})


def test_a_skipped_indicators_message_does_not_shift_later_pairs():
    sent = {10: 0.0, 20: 0.01, 30: 0.02}
    inds = [(10, 0.008), (20, 0.018), (30, 0.028)]
    # the controller skipped 20 (newest only): no cmd_vel for it
    got = pair_commands(inds, [0.0085, 0.0285], sent)
    assert got[10] == pytest.approx(0.0085) and got[30] == pytest.approx(0.0085)
    assert got[20] == pytest.approx(0.0185)          # over-estimated, this triple only


def test_dropped_triples_and_unknown_stamps():
    sent = {10: 0.0, 20: 0.01, 30: 0.02}
    # triple 20 never reached fusion; 99 is not the bench's (a warm-up leftover)
    inds = [(99, 0.001), (10, 0.008), (30, 0.029)]
    got = pair_commands(inds, [0.002, 0.009, 0.030], sent)
    assert got == pytest.approx({10: 0.009, 30: 0.010})
    assert pair_commands([(30, 0.029)], [0.01], sent) == {}      # its answer has not come


def test_cpu_seconds_of_this_process():
    t = cpu_seconds(os.getpid())
    assert t is not None and t > 0
    assert cpu_seconds(2 ** 22 + 12345) is None
    got = cpu_per_triple({'a': 1.0, 'b': 2.0}, {'a': 1.3, 'b': 2.1}, 100)
    assert got == pytest.approx({'a': 3.0, 'b': 1.0, 'total': 4.0})
