"""``vilc view`` in a real browser: Debian's Chromium, headless, driven by selenium with Debian's
chromium-driver, against a lockstep server with the Duplo scene. The viewer runs as a process of its own
(``vilc view``), as a user runs it. Screenshots and the measured delay are kept in
``test-artifacts/view/`` (git-ignored)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from vilc.client import Arm
from vilc.protocol import lease_pb2
from vilc.tools.view import browser

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "view"
READY = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
MOVED = (0.6, -0.3, 0.3, -1.9, 0.0, 1.8, 0.4)


@pytest.fixture(scope="module")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="module")
def server():
    from vilc.tools.embedded import EmbeddedServer

    with EmbeddedServer(clock="lockstep", scene="duplo") as s:
        yield s


@pytest.fixture(scope="module")
def chrome():
    missing = browser.available()
    assert not missing, f"the browser tests need Debian's chromium and chromium-driver (missing: {missing})"
    d = browser.driver(1400, 900)
    yield d
    d.quit()


def _still(arm: Arm, seconds: float = 1.0) -> None:
    """Wait for the page to catch up with an arm at rest (the viewer draws at 30 Hz)."""
    time.sleep(seconds)


#: the share of the 3D canvas left of viser's panel at this window size (the panel's plots change by themselves)
SCENE_SHARE = 0.72


def _canvas(chrome, artifacts: Path, name: str) -> np.ndarray:
    ratio = chrome.execute_script("return window.devicePixelRatio") or 1.0
    x, y, w, h = browser.canvas_box(chrome)
    return browser.crop(browser.screenshot(chrome, artifacts / f"{name}.png"), (x, y, int(w * SCENE_SHARE), h), ratio)


def test_page_shows_the_arm_moving_without_commanding(server, chrome, artifacts):
    proc, url = browser.start_view(["--connect", server.endpoint, "--port", "0"], artifacts / "view.log")
    try:
        assert url.startswith("http://127.0.0.1:"), url  # loopback unless told otherwise
        browser.open_page(chrome, url)
        chrome.execute_script(browser.DELAY_PROBE)
        browser.dismiss_notifications(chrome)
        time.sleep(3.0)  # the meshes load
        # a viewer without --control has no operator's controls, and its process holds no lease
        assert chrome.find_elements(By.CSS_SELECTOR, "[role=slider]") == []
        assert "operator" not in chrome.find_element(By.TAG_NAME, "body").text
        with Arm(connect=server.endpoint) as arm:
            arm.take_control()  # not forced: the viewer did not take the lease
            assert arm.in_control or arm.lease is None or arm.lease.holder.pid != proc.pid
            arm.goto_joints(READY, duration=1.0)
            _still(arm, 2.0)
            a = _canvas(chrome, artifacts, "live_ready")
            _still(arm, 1.0)
            a2 = _canvas(chrome, artifacts, "live_ready_again")
            arm.goto_joints(MOVED, duration=1.0)
            _still(arm, 2.0)
            b = _canvas(chrome, artifacts, "live_moved")
            status = chrome.find_element(By.TAG_NAME, "body").text
            lease = arm.lease
        # the canvas is not blank: the arm, the grid and the bricks on a white background
        grey = a.astype(float).mean(axis=2)
        assert grey.std() > 8.0, f"the 3D canvas looks blank (grey-level std {grey.std():.1f})"
        assert (grey < 200).mean() > 0.01, "fewer than 1 % of the canvas's pixels are not background"
        # a screenshot changes when the arm moves, far more than between two frames at rest (the share of
        # pixels that changed by more than 40 grey levels; software rendering shades a few edges differently)
        changed = lambda x, y: float((np.abs(x.astype(float) - y).mean(axis=2) > 40).mean())  # noqa: E731
        still, moved = changed(a, a2), changed(a, b)
        assert moved > 0.003 and moved > 10 * still, f"{moved:.2%} of the pixels changed when the arm moved, {still:.2%} at rest"
        assert "skill" in status and "deadline misses" in status and "safety clips" in status
        # the lease went to the test's client, never to the viewer
        assert lease is not None and lease.holder.pid != proc.pid
        # end-to-end delay: the state's own UNIX time to the browser's next painted frame after it showed it
        probe = chrome.execute_script("return window.__vilc")
        delays, dom = np.asarray(probe["delays"]) * 1e3, np.asarray(probe["dom"]) * 1e3
        drawn = np.asarray(probe["drawn"])
        assert delays.size >= 10, f"only {delays.size} frames reached the page"
        fps = (drawn.size - 1) / (drawn[-1] - drawn[0])
        pct = lambda x: {"p50": float(np.percentile(x, 50)), "p95": float(np.percentile(x, 95)),  # noqa: E731
                         "max": float(x.max())}
        figures = {"delay_ms": pct(delays), "to_dom_ms": pct(dom), "frames": int(delays.size), "page_fps": float(fps),
                   "chromium": browser.chromium_version()}
        (artifacts / "delay.json").write_text(json.dumps(figures, indent=1))
        print("view delay", figures)
        assert 0 < figures["delay_ms"]["p50"] < 1000, figures  # a sanity bound; the target (100 ms p95) is a figure
        assert fps > 0.5, figures
        assert browser.console_errors(chrome) == []
    finally:
        browser.stop_view(proc)


def test_control_takes_the_lease_and_the_slider_sets_the_stiffness(server, artifacts):
    chrome = browser.driver(1400, 900)  # a browser of its own: quitting it closes the page for sure
    proc, url = browser.start_view(["--connect", server.endpoint, "--port", "0", "--control"],
                                    artifacts / "view_control.log")
    with Arm(connect=server.endpoint) as reader:  # reads only: never takes the lease
        try:
            browser.open_page(chrome, url)
            browser.wait_for(chrome, "document.getElementById('vilc-banner') && "
                             "document.getElementById('vilc-banner').dataset.control === '1'", 60, "the control banner")
            deadline = time.monotonic() + 30
            while (reader.lease is None or reader.lease.holder.pid != proc.pid) and time.monotonic() < deadline:
                time.sleep(0.1)
            assert reader.lease.holder.pid == proc.pid, reader.lease
            assert "IN CONTROL" in chrome.find_element(By.ID, "vilc-banner").text
            browser.dismiss_notifications(chrome)
            slider = chrome.find_elements(By.CSS_SELECTOR, "[role=slider]")[0]  # translational stiffness
            assert slider.get_attribute("aria-valuemax") == "3000"
            slider.click()  # focus (and start the operator's stream at the slider's value)
            time.sleep(1.0)
            slider.send_keys(Keys.END)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not np.allclose(reader.state.K.diagonal()[:3], 3000.0):
                time.sleep(0.1)
            K = reader.state.K.diagonal()
            browser.screenshot(chrome, artifacts / "control.png")
            assert np.allclose(K[:3], 3000.0), f"the server's stiffness is {K[:3]} after the slider went to 3000"
            assert reader.skill_result(reader.state.skill_id).name == "operator"
            # closing the page gives the lease back, and the arm holds
            chrome.quit()
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and (reader.lease.event != lease_pb2.LEASE_RELEASED
                                                   or reader.state.skill_id != 0):
                time.sleep(0.1)
            assert reader.lease.previous.pid == proc.pid and not reader.lease.HasField("holder"), reader.lease
            assert reader.state.skill_id == 0  # the idle skill holds the arm
            assert proc.poll() is None  # the viewer runs on, without the lease
        finally:
            chrome.quit()
            browser.stop_view(proc)


def test_replay_shows_the_recorded_frame(server, chrome, artifacts, tmp_path):
    from vilc.tools.view.replay import Replay

    path = tmp_path / "run.mcap"
    with Arm(connect=server.endpoint) as arm:
        arm.goto_joints(READY, duration=0.5)
        with arm.record(path):
            arm.goto_joints(MOVED, duration=1.0)
            arm.goto_joints(READY, duration=1.0)
    replay = Replay(path, port=0)
    try:
        cols = replay.rec.state
        first = min(replay.rec.skills)  # the first move's rows: the arm mid-way between the two postures
        rows = np.flatnonzero(replay.rec.skill_rows(first))
        mid = rows[rows.size // 2]
        t = float(cols["time"][mid] - cols["time"][0]) + 1e-4  # s into the recording
        i = replay.seek(t)
        assert i == mid
        assert cols["time"][i] <= cols["time"][0] + t < cols["time"][i + 1]
        row = replay.scene.last_row
        assert int(row["seq"]) == int(cols["seq"][i])
        T = np.asarray(cols["O_T_EE"][i]).reshape(4, 4, order="F")
        np.testing.assert_allclose(replay.scene.ee.position, T[:3, 3], atol=1e-6)
        assert not np.allclose(cols["q"][i], READY, atol=0.05) and not np.allclose(cols["q"][i], MOVED, atol=0.05)
        replay.playing.value = False
        browser.open_page(chrome, replay.url)
        browser.dismiss_notifications(chrome)
        time.sleep(3.0)
        img = _canvas(chrome, artifacts, "replay")
        assert img.astype(float).mean(axis=2).std() > 8.0
        text = chrome.find_element(By.TAG_NAME, "body").text
        assert f"seq {int(cols['seq'][i])}" in text.replace(",", "")
        assert browser.console_errors(chrome) == []
    finally:
        replay.close()
