"""The review page's data rules (multicam_drive.review.labels) and its HTTP API, on a tiny data
set the test writes: filters, a correction marking exactly what changed as manual, the atomic
rewrite keeping every other array, rejections. The page itself in Chromium:
test_review_browser.py."""
from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest

from helpers.review_data import BAG_FRAMES, SIM_FRAMES, SOURCES, H, W, write_review_set
from multicam_drive.review.labels import ReviewError, ReviewSet, frame_confidence

MANUAL = SOURCES.index('manual')


@pytest.fixture
def data(tmp_path):
    return write_review_set(tmp_path / 'set')


def _load(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_frame_confidence_is_the_least_confident_kind_with_bottom_averaged_over_columns():
    n = 2
    conf = {'bottom': np.ones((n, 3, 4), np.float32), 'intersection': np.ones((n, 3)),
            'steering': np.ones(n), 'command': np.ones(n)}
    conf['bottom'][0, 1, 0] = 0.0            # one doubtful column of four: camera mean 0.75
    conf['command'][1] = 0.4
    assert frame_confidence(conf) == pytest.approx([0.75, 0.4])


def test_filters_list_the_low_confidence_frames_and_a_source(data):
    ds = ReviewSet(data)
    assert ds.frames == BAG_FRAMES + SIM_FRAMES
    assert ds.list_frames()['frames'] == list(range(7))
    low = ds.list_frames(0.5)
    assert low['frames'] == [1, 3] and low['confidence'] == pytest.approx([0.2, 0.3])
    assert ds.list_frames(0.25)['frames'] == [1]
    assert ds.list_frames(None, 'network')['frames'] == [1]
    assert ds.list_frames(None, 'sim')['frames'] == [4, 5, 6]      # no label keys: simulator
    assert ds.list_frames(None, 'cmd_vel')['frames'] == [0, 1, 2, 3]
    with pytest.raises(ReviewError, match="source 'joystick' is not one of"):
        ds.list_frames(None, 'joystick')


def test_a_correction_marks_only_what_changed_and_keeps_every_other_array(data):
    path = data / 'shard_bag_000000.npz'
    before = _load(path)
    ds = ReviewSet(data)
    frame = ds.apply(1, {'bottom': {'0': {'5': 40, '6': 41}}, 'intersection': {'2': 1},
                         'command': 2})
    after = _load(path)
    assert set(after) == set(before)
    for key in set(before) - {'bottom', 'intersection', 'command', 'label_source_bottom',
                              'label_confidence_bottom', 'label_source_intersection',
                              'label_confidence_intersection', 'label_source_command',
                              'label_confidence_command'}:
        np.testing.assert_array_equal(after[key], before[key], err_msg=key)
        assert after[key].dtype == before[key].dtype
    assert after['bottom'].dtype == np.int16 and after['command'].dtype == np.int8
    assert after['bottom'][1, 0, 5:7].tolist() == [40, 41]
    changed = np.zeros_like(before['bottom'], bool)
    changed[1, 0, 5:7] = True
    np.testing.assert_array_equal(after['bottom'][~changed], before['bottom'][~changed])
    assert after['label_source_bottom'][1, 0, 5:7].tolist() == [MANUAL, MANUAL]
    assert after['label_confidence_bottom'][1, 0, 5:7].tolist() == [1.0, 1.0]
    # the columns not dragged over keep the network's source and its doubt
    assert after['label_source_bottom'][1, 0, 7] == SOURCES.index('network')
    assert after['label_confidence_bottom'][1, 0, 7] == pytest.approx(0.2)
    assert after['intersection'][1].tolist() == [*before['intersection'][1, :2].tolist(), 1]
    assert after['label_source_intersection'][1].tolist() == [SOURCES.index('path')] * 2 + [
        MANUAL]
    assert after['command'][1] == 2 and after['label_source_command'][1] == MANUAL
    assert after['label_confidence_command'][1] == 1.0
    assert frame['bottom'][0][5] == 40 and frame['source']['intersection'][2] == MANUAL
    assert not list(data.glob('.*.tmp'))                      # the temporary file was renamed
    # a new ReviewSet (the next session) reads the correction back
    again = ReviewSet(data).frame(1)
    assert again['bottom'][0][5:7] == [40, 41] and again['command'] == 2


def test_accept_makes_every_label_of_the_frame_manual_and_leaves_the_low_list(data):
    ds = ReviewSet(data)
    ds.apply(3, {'accept': True})
    after = _load(data / 'shard_bag_000000.npz')
    for kind in ('bottom', 'intersection', 'steering', 'command'):
        assert (after[f'label_source_{kind}'][3] == MANUAL).all(), kind
        assert (after[f'label_confidence_{kind}'][3] == 1.0).all(), kind
    assert ds.list_frames(0.5)['frames'] == [1]


def test_accept_leaves_unlabelled_values_unlabelled(data):
    path = data / 'shard_bag_000000.npz'
    arrays = _load(path)
    none = SOURCES.index('none')
    arrays['label_source_bottom'][2, 1, :10] = none          # placeholder rows
    arrays['bottom'][2, 1, :10] = 0
    arrays['label_confidence_bottom'][2, 1, :10] = 0.0
    arrays['label_source_steering'][2] = none
    arrays['label_confidence_steering'][2] = 0.0
    np.savez(path, **arrays)
    ReviewSet(data).apply(2, {'accept': True})
    after = _load(path)
    assert (after['label_source_bottom'][2, 1, :10] == none).all()
    assert (after['label_confidence_bottom'][2, 1, :10] == 0.0).all()
    assert (after['label_source_bottom'][2, 1, 10:] == MANUAL).all()
    assert (after['label_source_bottom'][2, [0, 2]] == MANUAL).all()
    assert after['label_source_steering'][2] == none
    assert after['label_confidence_steering'][2] == 0.0
    assert after['label_source_command'][2] == MANUAL
    # setting an unlabelled column by hand labels it
    ReviewSet(data).apply(2, {'bottom': {'1': {'3': 40}}})
    after = _load(path)
    assert after['label_source_bottom'][2, 1, 3] == MANUAL and after['bottom'][2, 1, 3] == 40


def test_a_simulator_shard_gets_label_keys_on_its_first_correction(data):
    meta = json.loads((data / 'meta.json').read_text())
    del meta['label_sources']
    (data / 'meta.json').write_text(json.dumps(meta))
    path = data / 'shard_simple_000001.npz'
    before = _load(path)
    assert 'label_source_bottom' not in before
    ReviewSet(data).apply(BAG_FRAMES + 2, {'intersection': {'1': 1 - before['intersection'][2,
                                                                                          1]}})
    after = _load(path)
    sim = SOURCES.index('sim')
    assert after['label_source_intersection'].tolist() == [[sim] * 3, [sim] * 3,
                                                          [sim, MANUAL, sim]]
    assert (after['label_source_bottom'] == sim).all()
    assert (after['label_confidence_bottom'] == 1.0).all()
    assert after['intersection'][2, 1] == 1 - before['intersection'][2, 1]
    meta = json.loads((data / 'meta.json').read_text())
    assert meta['label_sources'] == SOURCES and meta['shards'][1]['frames'] == SIM_FRAMES


@pytest.mark.parametrize('edit, kind', [
    ({'bottom': {'0': {'5': H}}}, 'bad_bottom'),              # below the image
    ({'bottom': {'0': {'5': H // 4 - 1}}}, 'bad_bottom'),     # above the horizon
    ({'bottom': {'0': {str(W): 30}}}, 'bad_bottom'),          # no such column
    ({'bottom': {'3': {'5': 30}}}, 'bad_bottom'),             # no such camera
    ({'bottom': [1, 2]}, 'bad_bottom'),
    ({'intersection': {'0': 2}}, 'bad_intersection'),
    ({'command': 3}, 'bad_command'),
    ({'command': 1.5}, 'bad_command'),
    ({'command': True}, 'bad_command'),
    ({'turn_ahead': -1}, 'bad_turn_ahead'),
    ({'steering': 0.1}, 'unknown_field'),
    ({}, 'empty_edit'),
])
def test_bad_corrections_are_rejected_and_the_shard_is_untouched(data, edit, kind):
    path = data / 'shard_bag_000000.npz'
    raw = path.read_bytes()
    with pytest.raises(ReviewError) as err:
        ReviewSet(data).apply(0, edit)
    assert err.value.kind == kind
    assert path.read_bytes() == raw


def test_not_a_data_set(tmp_path):
    with pytest.raises(ReviewError, match='no meta.json'):
        ReviewSet(tmp_path)
    (tmp_path / 'meta.json').write_text('{"format": "other/1"}')
    with pytest.raises(ReviewError, match="format 'other/1'"):
        ReviewSet(tmp_path)


@pytest.fixture
def served(data):
    import io

    from multicam_drive.review.server import make_server

    log = io.StringIO()
    server = make_server(ReviewSet(data), '127.0.0.1', 0, log_stream=log)
    thread = threading.Thread(target=server.serve_forever, kwargs={'poll_interval': 0.05},
                              daemon=True)
    thread.start()
    try:
        yield f'http://127.0.0.1:{server.server_address[1]}', log
    finally:
        server.shutdown()
        server.server_close()


def _get(url):
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers['Content-Type'], r.read()


def _post(url, body: bytes):
    req = urllib.request.Request(url, data=body, method='POST',
                                 headers={'Content-Type': 'application/json'})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_http_api_serves_the_page_frames_images_and_saves(served, data):
    import cv2

    base, log = served
    status, ctype, page = _get(base + '/')
    assert status == 200 and ctype.startswith('text/html') and b'id="cams"' in page
    meta = json.loads(_get(base + '/api/meta')[2])
    assert (meta['width'], meta['height'], meta['manual']) == (W, H, MANUAL)
    assert (meta['min_row'], meta['max_row']) == (H // 4, H - 1)
    assert json.loads(_get(base + '/api/frames?below=0.5')[2])['frames'] == [1, 3]
    assert json.loads(_get(base + '/api/frames?source=sim')[2])['frames'] == [4, 5, 6]
    status, ctype, png = _get(base + '/api/image/5/2.png')
    assert ctype == 'image/png'
    rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR),
                       cv2.COLOR_BGR2RGB)
    shard = _load(data / 'shard_simple_000001.npz')
    np.testing.assert_array_equal(rgb, shard['images'][1, 2])
    status, frame = _post(base + '/api/frame/2', json.dumps(
        {'bottom': {'1': {'0': 30}}}).encode())
    assert status == 200 and frame['bottom'][1][0] == 30
    assert _load(data / 'shard_bag_000000.npz')['bottom'][2, 1, 0] == 30
    assert log.getvalue() == ''


def test_http_api_rejects_bad_requests_with_one_log_line_per_kind(served, data):
    base, log = served
    raw = (data / 'shard_bag_000000.npz').read_bytes()
    for _ in range(3):
        status, err = _post(base + '/api/frame/0', b'{"command": 7}')
        assert status == 400 and err['error'] == 'bad_command'
        assert 'outside [0, 2]' in err['message']
    status, err = _post(base + '/api/frame/0', b'not json')
    assert (status, err['error']) == (400, 'bad_json')
    status, err = _post(base + '/api/frame/99', b'{"command": 1}')
    assert (status, err['error']) == (404, 'no_frame')
    with pytest.raises(urllib.error.HTTPError) as exc:
        _get(base + '/api/frames?below=low')
    assert exc.value.code == 400
    assert (data / 'shard_bag_000000.npz').read_bytes() == raw
    lines = log.getvalue().splitlines()
    assert sum('[bad_command]' in line for line in lines) == 1      # throttled
    assert {'[bad_json]', '[no_frame]', '[bad_below]'} <= {
        line.split()[2].rstrip(':') for line in lines}


def test_cli_refuses_a_folder_that_is_no_data_set(tmp_path, capsys):
    from multicam_drive.tools.cli import main

    assert main(['review', str(tmp_path), '--no-browser', '--port', '0']) == 1
    assert 'no meta.json' in capsys.readouterr().err


def _start_review(data, *args):
    """``multicam-drive review`` as a process: (process, the address line, its stderr so far)."""
    import os
    import select
    import subprocess
    import sys
    import time
    from pathlib import Path

    proc = subprocess.Popen([str(Path(sys.executable).parent / 'multicam-drive'), 'review',
                             str(data), '--port', '0', '--no-browser', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out = err = b''
    deadline = time.monotonic() + 60
    while not out.endswith(b'\n') and time.monotonic() < deadline and proc.poll() is None:
        for f in select.select([proc.stdout, proc.stderr], [], [], 0.2)[0]:
            chunk = os.read(f.fileno(), 4096)
            if f is proc.stdout:
                out += chunk
            else:
                err += chunk
    return proc, out.decode(), err.decode()


def test_cli_serves_this_computer_only_unless_told_and_then_warns(data):
    proc, url, err = _start_review(data)
    try:
        assert url.startswith('http://127.0.0.1:'), (url, err)
        assert 'warning' not in err
        meta = json.loads(_get(url.strip() + 'api/meta')[2])
        assert meta['frames'] == BAG_FRAMES + SIM_FRAMES
    finally:
        proc.terminate()
        proc.wait(10)
    proc, url, err = _start_review(data, '--host', '0.0.0.0')
    try:
        assert url.startswith('http://0.0.0.0:'), (url, err)
        assert 'warning: host 0.0.0.0: the review page is open to other machines' in err
    finally:
        proc.terminate()
        proc.wait(10)


def test_a_broken_or_pickled_shard_is_refused_with_its_name(data, served):
    base, log = served
    path = data / 'shard_simple_000001.npz'
    arrays = _load(path)
    np.savez(path, **{**arrays, 'note': np.array([{'a': 1}], dtype=object)})
    with pytest.raises(ReviewError, match='shard_simple_000001.npz: not a readable shard'):
        ReviewSet(data).frame(BAG_FRAMES)
    path.write_bytes(b'PK\x03\x04 truncated')
    with pytest.raises(ReviewError, match='not a readable shard'):
        ReviewSet(data).list_frames()
    np.savez(path, **{**arrays, 'label_source_bottom': np.zeros((SIM_FRAMES, 3), np.uint8),
                      'label_confidence_bottom': np.ones((SIM_FRAMES, 3), np.float32)})
    with pytest.raises(ReviewError, match=r'label_source_bottom has shape \(3, 3\)'):
        ReviewSet(data).list_frames()
    # over HTTP: a 400 naming the shard, and the server goes on serving the other one
    with pytest.raises(urllib.error.HTTPError) as exc:
        _get(f'{base}/api/frame/{BAG_FRAMES}')
    assert exc.value.code == 400 and b'bad_shard' in exc.value.read()
    assert _get(base + '/api/frame/0')[0] == 200
