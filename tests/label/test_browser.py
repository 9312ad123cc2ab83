"""The app in a real browser: headless Chromium (Debian's ``chromium`` and ``chromium-driver``)
driven by Selenium through ``python -m mbw label ROOT --run RUN``: label a frame (clicks in
skeleton order, not visible, undo), accept a suggestion of the shape prior, correct a flagged
frame in review, reload, zoom and pan (clicks land on the image pixel under the cursor), two tabs
on one frame (the stale one is refused and reloads), and the skeleton editor on a new recording.
One browser and one server for the module. Skipped when Chromium or its driver is not installed."""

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
from selenium.webdriver.common.actions.wheel_input import ScrollOrigin  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402


def serve(*args: str):
    """Start ``mbw label ARGS --no-browser``: (process, base URL, token)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "mbw", "label", *args, "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    url = proc.stdout.readline().strip()
    if not (url.startswith("http://127.0.0.1:") and "token=" in url):
        proc.terminate()
        raise AssertionError(f"no URL from mbw label: {url!r}")
    return proc, url.split("/?")[0], url.split("token=")[1]


@pytest.fixture(scope="module")
def server(recording_with_run):
    root, run = recording_with_run
    proc, base, token = serve(str(root), "--run", str(run))
    try:
        yield base, token, root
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


def on_screen(drv, view: int, x: float, y: float) -> tuple[float, float]:
    """Where image pixel (x, y) of ``view`` is drawn now: CSS pixels from the canvas centre."""
    sx, sy, w, h = drv.execute_script(
        "const v = S.views[arguments[0]]; const [sx, sy] = v.toScreen([arguments[1], arguments[2]]);"
        "const r = v.canvas.getBoundingClientRect(); const k = r.width / v.canvas.width;"
        "return [sx * k, sy * k, r.width, r.height];", view, x, y)
    return sx - w / 2, sy - h / 2


def canvas_of(drv, view: int):
    return drv.find_elements(By.CSS_SELECTOR, "canvas[data-view]")[view]


def click_at(drv, view: int, dx: float, dy: float) -> None:
    """Click ``(dx, dy)`` CSS pixels from the centre of ``view``'s canvas."""
    ActionChains(drv).move_to_element_with_offset(canvas_of(drv, view), dx, dy).click().perform()


def click_image(drv, view: int, x: float, y: float) -> None:
    """Click at image pixel (x, y) of ``view``."""
    click_at(drv, view, *on_screen(drv, view, x, y))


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
    assert f"{review['rows'][0]['residual']:.3f}" in browser.find_element(By.ID, "rows").text  # the list shows it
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


def screen_scale(drv, view: int) -> float:
    """CSS pixels per image pixel of ``view`` now."""
    return drv.execute_script(
        "const v = S.views[arguments[0]]; return v.scale * v.canvas.getBoundingClientRect().width / v.canvas.width",
        view)


def test_zoom_and_pan_then_click(server, browser) -> None:
    """The wheel zooms about the cursor and shift-drag pans; a click then lands on the image pixel
    under the pointer (worked out here from the zoom and pan, not from the page's transform)."""
    base, _, root = server
    open_frame(browser, base, "label", 8)
    a = np.array([60.0, 45.0])
    dx, dy = on_screen(browser, 0, *a)  # fitted: image pixel a is drawn here
    s0 = screen_scale(browser, 0)
    canvas = canvas_of(browser, 0)
    ActionChains(browser).scroll_from_origin(ScrollOrigin.from_element(canvas, int(dx), int(dy)), 0, -400).perform()
    wait(lambda: screen_scale(browser, 0) > 1.5 * s0)
    s1 = screen_scale(browser, 0)
    click_at(browser, 0, int(dx), int(dy))  # zoomed about the pointer: still pixel a
    settle(browser)
    np.testing.assert_allclose(disk(root)[8, 0, 0], a, atol=1.0 / s1 + 0.5)
    pan = np.array([40, 25])
    (ActionChains(browser).move_to_element_with_offset(canvas, int(dx), int(dy)).key_down(Keys.SHIFT)
     .click_and_hold().move_by_offset(20, 12).move_by_offset(20, 13).release().key_up(Keys.SHIFT).perform())
    click_at(browser, 0, int(dx), int(dy))  # the image moved by `pan` screen pixels under the pointer
    settle(browser)
    W = disk(root)[8, 0]
    np.testing.assert_allclose(W[0], a, atol=1.0 / s1 + 0.5)  # the pan placed nothing
    np.testing.assert_allclose(W[1], a - pan / s1, atol=1.0 / s1 + 0.5)
    assert np.isnan(W[2:]).all()
    browser.find_element(By.TAG_NAME, "body").send_keys("0")  # fit again
    assert abs(screen_scale(browser, 0) - s0) < 1e-6


def test_two_tabs_on_one_frame(server, browser) -> None:
    """A click in a tab whose copy of the frame is stale is refused (409): the tab says so and
    shows what is on disk; nothing of the other tab's edit is lost."""
    base, _, root = server
    first = browser.current_window_handle
    open_frame(browser, base, "label", 16)
    browser.switch_to.new_window("tab")
    try:
        open_frame(browser, base, "label", 16)  # the second tab, same frame, same (empty) labels
        second = browser.current_window_handle
        browser.switch_to.window(first)
        click_image(browser, 0, 50.0, 40.0)  # joint 1 in the first tab
        settle(browser)
        browser.switch_to.window(second)
        click_image(browser, 0, 90.0, 70.0)  # joint 1 too, from the stale copy
        wait(lambda: "another tab" in browser.find_element(By.ID, "status").text)
        W = disk(root)[16, 0]
        np.testing.assert_allclose(W[0], [50, 40], atol=1.0)  # not overwritten
        assert np.isnan(W[1:]).all()
        shown = browser.execute_script("return S.W[0][0]")
        np.testing.assert_allclose(shown, [50, 40], atol=1.0)  # the tab reloaded the frame from disk
        browser.execute_script("S.cursor[0] = 1")
        click_image(browser, 0, 90.0, 70.0)  # now based on the current version: saved
        settle(browser)
        W = disk(root)[16, 0]
        np.testing.assert_allclose(W[:2], [[50, 40], [90, 70]], atol=1.0)
    finally:
        browser.close()
        browser.switch_to.window(first)


def test_skeleton_editor_on_a_new_recording(scene, browser, tmp_path) -> None:
    """A recording without skeleton.json: the label page opens the editor; a bone naming an unknown
    joint is refused on the page, then names, a bone and a pair are saved to ROOT/skeleton.json and
    clicks are labels of that skeleton. (Served as ``localhost``: its own session cookie.)"""
    from tests.label.conftest import make_root

    root = make_root(scene, tmp_path / "new")
    (root / "skeleton.json").unlink()
    proc, base, token = serve(str(root))
    try:
        base = base.replace("127.0.0.1", "localhost")
        browser.get(f"{base}/label?token={token}")
        dlg = wait(lambda: browser.find_element(By.ID, "skeleton").get_attribute("open") is not None
                   and browser.find_element(By.ID, "skeleton"))
        dlg.find_element(By.ID, "sk-names").send_keys("nose\nleft_ear\nright_ear\ntail")
        dlg.find_element(By.ID, "sk-bones").send_keys("nose - left_ear\nnose - tial")
        dlg.find_element(By.ID, "sk-save").click()
        wait(lambda: "unknown joint" in dlg.find_element(By.ID, "sk-error").text)
        assert not (root / "skeleton.json").exists()
        bones = dlg.find_element(By.ID, "sk-bones")
        bones.clear()
        bones.send_keys("nose - left_ear\nnose - right_ear\nnose - tail")
        dlg.find_element(By.ID, "sk-pairs").send_keys("left_ear - right_ear")
        dlg.find_element(By.ID, "sk-save").click()
        wait(lambda: browser.execute_script("return document.body.dataset.frame") == "0")
        saved = json.loads((root / "skeleton.json").read_text())
        assert saved["names"] == ["nose", "left_ear", "right_ear", "tail"]
        assert saved["bones"] == [[0, 1], [0, 2], [0, 3]] and saved["pairs"] == [[1, 2]]
        assert browser.find_element(By.ID, "skeleton").get_attribute("open") is None
        assert [li.text.split("\n")[0] for li in browser.find_elements(By.CSS_SELECTOR, "#joints li")] == [
            "1. nose", "2. left_ear", "3. right_ear", "4. tail"]
        click_image(browser, 1, 30.0, 20.0)
        settle(browser)
        W = disk(root)
        assert W.shape == (40, 2, 4, 2)
        np.testing.assert_allclose(W[0, 1, 0], [30, 20], atol=1.0)
    finally:
        proc.terminate()
        proc.wait(30)
