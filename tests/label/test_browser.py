"""The app in a real browser: headless Chromium (Debian's ``chromium`` and ``chromium-driver``)
driven by Selenium through ``python -m mbw label ROOT --run RUN``: label a frame (clicks in
skeleton order, not visible, undo), accept a suggestion of the shape prior, correct a flagged
frame in review, and reload. Skipped when Chromium or its driver is not installed."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from mbw.io.zoo import load_zoo

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver") or ("/usr/bin/chromedriver" if Path("/usr/bin/chromedriver").exists() else None)
if CHROMIUM is None or DRIVER is None:
    pytest.skip("needs chromium and chromium-driver (apt-get install chromium chromium-driver)",
                allow_module_level=True)
webdriver = pytest.importorskip("selenium.webdriver")
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402


@pytest.fixture(scope="module")
def server(recording_with_run):
    root, run = recording_with_run
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "mbw", "label", str(root), "--run", str(run), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and "token=" in url, url
        yield url.split("/?")[0], url.split("token=")[1], root
    finally:
        proc.terminate()
        proc.wait(30)


@pytest.fixture(scope="module")
def browser(server):
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,800"):
        opts.add_argument(a)
    drv = webdriver.Chrome(service=webdriver.ChromeService(DRIVER), options=opts)
    base, token, _ = server
    drv.get(f"{base}/?token={token}")  # sets the session cookie
    yield drv
    drv.quit()


def api(server, path: str) -> dict:
    base, token, _ = server
    with urllib.request.urlopen(f"{base}{path}?token={token}", timeout=30) as r:
        return json.load(r)


def wait(cond, timeout: float = 20.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        out = cond()
        if out:
            return out
        time.sleep(0.1)
    raise AssertionError("timed out")


def disk(root: Path) -> np.ndarray:
    return load_zoo(root / "annot").W_gt


def open_frame(drv, base: str, page: str, frame: int) -> None:
    drv.get(f"{base}/{page}?frame={frame}")
    wait(lambda: drv.execute_script("return document.body.dataset.frame") == str(frame))


def click_image(drv, view: int, x: float, y: float) -> None:
    """Click at image pixel (x, y) of ``view``."""
    canvas = drv.find_elements(By.CSS_SELECTOR, "canvas[data-view]")[view]
    sx, sy, w, h = drv.execute_script(
        "const v = S.views[arguments[0]]; const [sx, sy] = v.toScreen([arguments[1], arguments[2]]);"
        "const r = v.canvas.getBoundingClientRect(); const k = r.width / v.canvas.width;"
        "return [sx * k, sy * k, r.width, r.height];", view, x, y)
    ActionChains(drv).move_to_element_with_offset(canvas, sx - w / 2, sy - h / 2).click().perform()


def settle(drv) -> None:
    drv.execute_script("return S.saving.then(() => true)")
    wait(lambda: drv.execute_script("return document.getElementById('status').textContent.startsWith('saved')"))


def test_pick_frames(server, browser) -> None:
    base, _, _ = server
    browser.get(f"{base}/pick")
    cards = wait(lambda: browser.find_elements(By.CSS_SELECTOR, ".card"))
    suggested = sorted(int(c.get_attribute("data-frame")) for c in cards)
    assert len(suggested) == 3  # at least 3 frames for the shape prior (1.5% of 40 is less)
    cards[0].click()  # drop it
    wait(lambda: api(server, "/api/pick")["selection"] == suggested[1:])
    browser.find_elements(By.CSS_SELECTOR, ".card")[0].click()  # and add it back
    wait(lambda: api(server, "/api/pick")["selection"] == suggested)


def test_label_a_frame_then_reload(server, browser) -> None:
    base, _, root = server
    open_frame(browser, base, "label", 3)
    clicks = [(40.0, 50.0), (50.0, 45.0), (60.0, 52.0)]
    for x, y in clicks:
        click_image(browser, 0, x, y)
    settle(browser)
    browser.find_element(By.TAG_NAME, "body").send_keys("x")  # joint 4 not visible
    click_image(browser, 0, 80.0, 60.0)  # -> joint 5
    settle(browser)
    W = disk(root)[3, 0]
    np.testing.assert_allclose(W[:3], clicks, atol=1.0)
    assert np.isnan(W[3]).all() and np.allclose(W[4], [80, 60], atol=1.0)
    browser.find_element(By.TAG_NAME, "body").send_keys("u")  # undo the last click
    wait(lambda: np.isnan(disk(root)[3, 0, 4]).all())
    browser.refresh()  # a reload shows what is on disk
    wait(lambda: browser.execute_script("return document.body.dataset.frame") == "3")
    shown = browser.execute_script("return S.W[0].slice(0, 5)")
    assert [p is None for p in shown] == [False, False, False, True, True]
    np.testing.assert_allclose(shown[:3], clicks, atol=1.0)


def test_accept_a_suggestion(server, browser) -> None:
    base, _, root = server
    wait(lambda: api(server, "/api/info")["prior"]["state"] == "ready", timeout=120)
    open_frame(browser, base, "label", 30)
    for v in (0, 1):
        for j, (x, y) in enumerate([(40, 50), (55, 47), (65, 52)]):
            click_image(browser, v, x + 3 * v, y + j)
    settle(browser)
    ghosts = wait(lambda: browser.execute_script("return S.ghosts && S.ghosts[1][3] && S.ghosts[1]"))
    assert all(g is not None for g in ghosts[3:]), ghosts  # the prior proposes every joint not clicked
    browser.find_element(By.TAG_NAME, "body").send_keys("a")  # accept joint 4 of view 2 (the active view)
    settle(browser)
    wait(lambda: np.isfinite(disk(root)[30, 1, 3]).all())
    np.testing.assert_allclose(disk(root)[30, 1, 3], ghosts[3], atol=0.02)


def test_review_correction(server, browser) -> None:
    base, _, root = server
    browser.get(f"{base}/review")
    wait(lambda: browser.execute_script("return document.body.dataset.frame") is not None)
    frame = int(browser.execute_script("return document.body.dataset.frame"))
    review = api(server, "/api/review")
    assert frame == review["rows"][0]["frame"] and 10 <= frame <= 14
    run_w = np.array(browser.execute_script("return S.run.W[1]"), float)
    assert browser.execute_script("return S.run.status[1][0]") == "rejected"
    canvas = browser.find_elements(By.CSS_SELECTOR, "canvas[data-view]")[1]
    sx, sy, w, h = browser.execute_script(
        "const v = S.views[1]; const [sx, sy] = v.toScreen(S.run.W[1][0]);"
        "const r = v.canvas.getBoundingClientRect(); const k = r.width / v.canvas.width;"
        "return [sx * k, sy * k, r.width, r.height];")
    scale = browser.execute_script(
        "const v = S.views[1]; return v.scale * v.canvas.getBoundingClientRect().width / v.canvas.width")
    (ActionChains(browser).move_to_element_with_offset(canvas, sx - w / 2, sy - h / 2).click_and_hold()
     .move_by_offset(10, 0).move_by_offset(10, 0).release().perform())
    settle(browser)
    W = disk(root)[frame, 1]
    assert np.isfinite(W).all()  # the correction makes the whole view a manual label
    np.testing.assert_allclose(W[1:], run_w[1:], atol=0.01)
    np.testing.assert_allclose(W[0], run_w[0] + [20 / scale, 0], atol=1.5)
    assert review["command"] in browser.find_element(By.ID, "command").text
