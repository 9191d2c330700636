"""Headless Chromium through Selenium, with Debian's ``chromium`` and ``chromium-driver``
(.ci/run installs them): the review page's browser test, and its screenshot for docs/.

``python test/helpers/browser.py URL OUT.png [WIDTH HEIGHT]`` saves a screenshot of URL once
the page says it has a frame loaded (``body[data-state=clean]``).
"""
from __future__ import annotations

import shutil
import sys

CHROMIUM = ('chromium', 'chromium-browser', 'google-chrome')
DRIVER = ('chromedriver',)


def find(names: tuple[str, ...]) -> str | None:
    return next((p for p in map(shutil.which, names) if p), None)


def headless_chromium(width: int = 1700, height: int = 900):
    """A Selenium Chrome driver on the system's Chromium and chromedriver: given by path, so
    Selenium never tries to download a browser or a driver."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    browser, driver = find(CHROMIUM), find(DRIVER)
    if not browser or not driver:
        raise FileNotFoundError('headless Chromium needs chromium and chromedriver on PATH '
                                '(Debian: apt-get install chromium chromium-driver)')
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for arg in ('--headless=new', '--no-sandbox', '--disable-gpu', '--disable-dev-shm-usage',
                '--disable-extensions', '--no-first-run', f'--window-size={width},{height}',
                '--force-device-scale-factor=1'):
        opts.add_argument(arg)
    return webdriver.Chrome(options=opts, service=Service(executable_path=driver))


def wait_state(drv, state: str, timeout: float = 60.0, frame: int | None = None) -> None:
    """Wait until the review page's body says ``state`` (and shows ``frame``)."""
    from selenium.webdriver.support.ui import WebDriverWait

    def ready(d):
        body = d.find_element('tag name', 'body')
        return body.get_attribute('data-state') == state and (
            frame is None or body.get_attribute('data-frame') == str(frame))

    WebDriverWait(drv, timeout, poll_frequency=0.05).until(
        ready, message=f'the page never reached state {state!r}'
        + (f' on frame {frame}' if frame is not None else ''))


def main(argv: list[str]) -> int:
    url, out = argv[0], argv[1]
    width, height = (int(argv[2]), int(argv[3])) if len(argv) > 3 else (1700, 900)
    drv = headless_chromium(width, height)
    try:
        drv.get(url)
        wait_state(drv, 'clean')
        drv.save_screenshot(out)
    finally:
        drv.quit()
    print(out)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
