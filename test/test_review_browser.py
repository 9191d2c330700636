"""The review page in a real headless Chromium: ``multicam-drive review`` runs as its own
process on a tiny data set; the test filters for low-confidence frames with a key, drags a
bottom-pixel line, toggles an intersection flag, cycles a command, saves with ``s`` and by
moving on, and reads the shard back with numpy. Every wait is on the page's DOM state.

Needs Debian's chromium and chromium-driver (.ci/run installs them) and selenium; without
them the test is skipped on a developer's machine and fails under CI.
"""
from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers.browser import CHROMIUM, DRIVER, find, headless_chromium, wait_state
from helpers.review_data import SOURCES, H, W, write_review_set

BIN = Path(sys.executable).parent
MANUAL = SOURCES.index('manual')
SCALE = 3                                  # the page draws each image pixel 3x3 CSS px

if not (find(CHROMIUM) and find(DRIVER)):
    if os.environ.get('CI'):
        raise RuntimeError('CI must run the review page test: install chromium and '
                           'chromium-driver (.ci/run does)')
    pytest.skip('no chromium / chromedriver on PATH (apt-get install chromium '
                'chromium-driver)', allow_module_level=True)
pytest.importorskip('selenium')


def _load(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture
def review_url(tmp_path):
    data = write_review_set(tmp_path / 'set')
    log = open(tmp_path / 'review.log', 'wb')  # noqa: SIM115 - closed below
    proc = subprocess.Popen([str(BIN / 'multicam-drive'), 'review', str(data), '--port', '0',
                             '--no-browser'], stdout=subprocess.PIPE, stderr=log)
    try:
        deadline = time.monotonic() + 60
        line = b''
        while not line.endswith(b'\n') and time.monotonic() < deadline \
                and proc.poll() is None:
            if select.select([proc.stdout], [], [], 0.2)[0]:
                line += proc.stdout.read1(4096)
        assert line.startswith(b'http://127.0.0.1:'), (line, (tmp_path / 'review.log')
                                                       .read_text())
        yield line.decode().strip(), data
    finally:
        proc.terminate()
        proc.wait(10)
        log.close()


def _pixel(canvas, col: int, row: int) -> tuple[int, int]:
    """Offset from the canvas centre (Selenium 4's origin) of image pixel (col, row)."""
    return (round((col + 0.5) * SCALE - W * SCALE / 2), round((row + 0.5) * SCALE
                                                             - H * SCALE / 2))


def test_correct_a_label_in_chromium_and_read_it_back(review_url):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    url, data = review_url
    shard = data / 'shard_bag_000000.npz'
    before = _load(shard)
    drv = headless_chromium()
    try:
        drv.get(url)
        wait_state(drv, 'clean', frame=0)
        body = drv.find_element(By.TAG_NAME, 'body')
        # l: only the frames below the confidence threshold (1: a doubtful line, 3: a flag)
        body.send_keys('l')
        wait_state(drv, 'clean', frame=1)
        assert drv.find_element(By.ID, 'position').text == '1 / 2 shown of 7'
        assert 'network' in drv.find_element(By.ID, 'src-0').text

        canvas = drv.find_element(By.ID, 'canvas-0')
        assert canvas.size == {'width': W * SCALE, 'height': H * SCALE}
        x0, y0 = _pixel(canvas, 10, 30)
        x1, _ = _pixel(canvas, 20, 30)
        (ActionChains(drv).move_to_element_with_offset(canvas, x0, y0).click_and_hold()
         .move_by_offset((x1 - x0) // 2, 0).move_by_offset(x1 - x0 - (x1 - x0) // 2, 0)
         .release().perform())
        wait_state(drv, 'dirty', frame=1)
        body.send_keys('3')                         # the right camera's intersection flag
        flag = drv.find_element(By.ID, 'flag-2')
        WebDriverWait(drv, 30, poll_frequency=0.05).until(
            lambda d: ('on' in flag.get_attribute('class')) == (before['intersection'][1, 2]
                                                                 == 0),
            message='the right flag did not toggle')
        body.send_keys('s')
        wait_state(drv, 'saved', frame=1)

        after = _load(shard)
        assert after['bottom'][1, 0, 10:21].tolist() == [30] * 11
        assert after['label_source_bottom'][1, 0, 10:21].tolist() == [MANUAL] * 11
        assert after['label_confidence_bottom'][1, 0, 10:21].tolist() == [1.0] * 11
        for col in (9, 21):                         # just outside the drag: untouched
            assert after['bottom'][1, 0, col] == before['bottom'][1, 0, col]
            assert after['label_source_bottom'][1, 0, col] == SOURCES.index('network')
        np.testing.assert_array_equal(after['bottom'][1, 1:], before['bottom'][1, 1:])
        assert after['intersection'][1, 2] == 1 - before['intersection'][1, 2]
        assert after['label_source_intersection'][1].tolist() == [SOURCES.index('path')] * 2 \
            + [MANUAL]
        assert after['label_confidence_intersection'][1, 2] == 1.0
        np.testing.assert_array_equal(after['images'], before['images'])

        # j: the next low-confidence frame; c cycles its command; k goes back, saving first
        body.send_keys('j')
        wait_state(drv, 'clean', frame=3)
        body.send_keys('c')
        wait_state(drv, 'dirty', frame=3)
        body.send_keys('k')
        wait_state(drv, 'clean', frame=1)
        after = _load(shard)
        assert after['command'][3] == (before['command'][3] + 1) % 3
        assert after['label_source_command'][3] == MANUAL
        # the page shows the saved line when it comes back to the frame
        assert drv.execute_script('return S.frame.bottom[0].slice(10, 21)') == [30] * 11
        assert drv.execute_script('return S.frame.source.bottom[0][15]') == MANUAL
    finally:
        drv.quit()
