"""Fuzzing msg_bridges (hypothesis) and running nodes with malformed messages.

2,000 generated messages through the bridges (1,000 faults that must be rejected with
BridgeError, 1,000 random ones that must not crash) and 450 faults into running nodes.
The >= 10,000-message run is ``multicam-drive fuzz --count 10000``.
"""
from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.results import (
    bottom_pixels_to_msg,
    make_header,
    msg_to_bottom_pixels,
)
from multicam_drive.tools.fuzz import (
    TOPICS,
    check_one,
    count_log_lines,
    decoders,
    fuzz_bridges,
    fuzz_nodes,
    make_fault,
    make_noise,
    valid_message,
)

FUZZ = settings(max_examples=1000, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])
DECODE = decoders()


@FUZZ
@given(topic=st.sampled_from(TOPICS), r=st.randoms(use_true_random=False))
def test_every_generated_fault_is_rejected_with_a_kind(topic, r):
    msg, family = make_fault(topic, r)
    res = check_one(DECODE[topic], msg, must_reject=True)
    assert res.startswith('rejected:'), (topic, family, res)


@FUZZ
@given(topic=st.sampled_from(TOPICS), r=st.randoms(use_true_random=False))
def test_random_fields_never_crash_a_bridge(topic, r):
    res = check_one(DECODE[topic], make_noise(topic, r), must_reject=False)
    assert not res.startswith('crash'), (topic, res)


@pytest.mark.parametrize('topic', TOPICS)
def test_valid_messages_pass_so_the_faults_are_what_is_rejected(topic):
    r = random.Random(7)
    for _ in range(20):
        assert check_one(DECODE[topic], valid_message(topic, r), False) == 'accepted'


def test_rejections_name_the_field_and_the_value():
    h = make_header(5, 'c')
    nan = bottom_pixels_to_msg(np.full(160, 30.0), h)
    rows = np.full(160, 30.0, '<f4')
    rows[17] = np.inf
    nan.data = rows.tobytes()
    with pytest.raises(BridgeError) as e:
        msg_to_bottom_pixels(nan, 128)
    assert e.value.kind == 'nan' and 'column 17' in str(e.value) and 'inf' in str(e.value)
    short = bottom_pixels_to_msg(np.full(160, 30.0), h)
    short.data = bytes(short.data[:100])
    with pytest.raises(BridgeError, match='has 100 bytes, needs 640') as e:
        msg_to_bottom_pixels(short, 128)
    assert e.value.kind == 'size'


def test_bridge_fuzz_run_counts():
    out = fuzz_bridges(800, seed=3, progress=False)
    assert out['messages'] == 800 and out['faults'] == 400 and out['noise'] == 400
    assert out['crashes'] == [] and out['accepted_faults'] == []
    assert out['rejected'] + out['accepted'] == 800
    assert out['rejected'] >= 400   # every fault, plus most of the noise
    # the faults cover the advertised families
    kinds = {k.split(':')[1] for k in out['kinds']}
    assert {'encoding', 'size', 'step', 'nan', 'stamp', 'command', 'decode', 'format',
            'range', 'name', 'shape'} <= kinds


def test_count_log_lines():
    text = ('[WARN] [1.0] [n]: rejected input [nan] (x1 so far): a\n'
            '[WARN] [6.0] [n]: rejected input [nan] (x9 so far): b\n'
            '[WARN] [6.1] [n]: rejected input [size] (x1 so far): c\nother line\n')
    assert count_log_lines(text) == {'nan': 2, 'size': 1}


@pytest.mark.timeout(120)
def test_faults_into_running_nodes(onnx_models, tmp_path):  # noqa: F811
    # 450 faults at 400/s (~1.2 s) into ingest (raw + compressed), perception, fusion and an
    # enabled controller
    out = fuzz_nodes(450, onnx_models.perception, tmp_path, seed=11, progress=False)
    assert out['node_messages'] == 450
    assert out['died'] == {}, out['died']
    assert out['cmd_vel'] > 10            # the enabled controller kept sending ...
    assert out['nonzero_cmd_vel'] == 0    # ... only zeros: nothing drove from a bad message
    assert out['outputs_from_bad'] == 0   # no image / result / indicators from a bad input
    logs = out['log_lines']
    # one throttled line per kind: the run is shorter than the 5 s period
    assert out['duration_s'] < 5.0
    for name, kinds in logs.items():
        assert all(n == 1 for n in kinds.values()), (name, kinds)
    assert {'encoding', 'size', 'step', 'stamp'} <= set(logs['raw/camera_ingest'])
    assert {'decode', 'format'} <= set(logs['jpeg/camera_ingest'])
    assert {'encoding', 'size', 'step'} <= set(logs['cam/perception'])
    assert {'nan', 'command', 'encoding', 'range', 'name'} <= set(logs['indicator_fusion'])
    assert {'nan', 'name', 'range'} <= set(logs['drive_controller'])
