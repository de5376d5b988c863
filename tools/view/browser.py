"""A headless Chromium driven by selenium, for the page's tests, its delay measurement and the README's
pictures: Debian's ``chromium`` and ``chromium-driver`` (``/usr/bin``), WebGL in software (SwiftShader)."""

from __future__ import annotations

import io
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np

CHROMIUM = os.environ.get("VILC_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("VILC_CHROMEDRIVER", "/usr/bin/chromedriver")

#: in the page: for every new state stamp the page shows, how old that state is [s] when the page's DOM
#: has it (``dom``) and at the next painted frame (``delays``: requestAnimationFrame after the DOM changed,
#: the frame that draws the scene updates sent before the stamp), and when that frame was drawn
DELAY_PROBE = """
window.__vilc = {delays: [], dom: [], seqs: [], drawn: []};
const probe = new MutationObserver(() => {
  const s = document.getElementById('vilc-stamp');
  if (!s) return;
  const seq = parseInt(s.dataset.seq), wall = parseFloat(s.dataset.wall);
  const v = window.__vilc;
  if (v.seqs.length && v.seqs[v.seqs.length - 1] === seq) return;
  v.seqs.push(seq);
  v.dom.push(Date.now() / 1000 - wall);
  requestAnimationFrame(() => { const now = Date.now() / 1000; v.delays.push(now - wall); v.drawn.push(now); });
});
probe.observe(document.body, {subtree: true, childList: true, characterData: true, attributes: true});
"""


def available() -> str:
    """'' when Chromium and its driver are installed, else what is missing."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not shutil.which(p)]
    return ", ".join(missing)


def driver(width: int = 1400, height: int = 900):
    """A headless Chromium window of ``width`` x ``height`` pixels that keeps the page's console log."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", f"--window-size={width},{height}", "--enable-unsafe-swiftshader",
                "--use-angle=swiftshader", "--disable-dev-shm-usage", "--hide-scrollbars", "--mute-audio"):
        opts.add_argument(arg)
    if os.geteuid() == 0:  # Chromium refuses to run as root with its sandbox (CI's containers)
        opts.add_argument("--no-sandbox")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(options=opts, service=Service(CHROMEDRIVER))
    # generous: on a loaded machine a software-rendered frame can take seconds, and chromedriver waits for
    # the renderer under the page-load timeout (a screenshot too)
    d.set_page_load_timeout(300)
    d.set_script_timeout(300)
    return d


def console_errors(d) -> list[str]:
    """The page's console messages of level SEVERE since the last call."""
    return [e["message"] for e in d.get_log("browser") if e.get("level") == "SEVERE"]


def wait_for(d, script: str, timeout: float = 60.0, what: str = "the page"):
    """Poll ``return <script>`` until it is truthy; returns its value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = d.execute_script(f"return {script}")
        if value:
            return value
        time.sleep(0.2)
    raise TimeoutError(f"{what}: `{script}` stayed false for {timeout:g} s")


def open_page(d, url: str, timeout: float = 90.0) -> None:
    """Load the page and wait until it draws states (the stamp carries a seq) and its 3D canvas exists.
    The console's earlier messages (a previous page's, such as its websocket retrying a stopped viewer) are
    dropped first, so :func:`console_errors` reports this page's own."""
    d.get("about:blank")
    d.get_log("browser")
    d.get(url)
    wait_for(d, "document.getElementById('vilc-stamp') && parseInt(document.getElementById('vilc-stamp').dataset.seq) > 0",
             timeout, "the state stamp")
    wait_for(d, "document.querySelectorAll('canvas').length > 0", timeout, "the 3D canvas")


def dismiss_notifications(d) -> None:
    """Close viser's toasts (its 'software WebGL' notice) so they stay out of pictures."""
    d.execute_script("document.querySelectorAll('.mantine-Notification-closeButton, button.mantine-CloseButton-root')"
                     ".forEach(b => b.click())")


def screenshot(d, path=None):
    """The window as an RGB array (H, W, 3); also written to ``path`` (PNG) when given."""
    from PIL import Image

    png = _capture(d)
    if path is not None:
        with open(path, "wb") as f:
            f.write(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _capture(d, tries: int = 3) -> bytes:
    """A PNG of the window through the DevTools protocol, asked again when the renderer was too busy to
    answer (chromedriver gives a screenshot 10 s; a starved software renderer can take longer)."""
    import base64

    from selenium.common.exceptions import TimeoutException, WebDriverException

    for i in range(tries):
        try:
            return base64.b64decode(d.execute_cdp_cmd("Page.captureScreenshot", {"format": "png"})["data"])
        except (TimeoutException, WebDriverException):
            if i == tries - 1:
                raise
            time.sleep(2.0)
    raise AssertionError("unreachable")


def canvas_box(d) -> tuple[int, int, int, int]:
    """(x, y, width, height) [CSS px] of the largest canvas: the 3D view (the plots are canvases too)."""
    return tuple(d.execute_script("""
        let best = null, area = 0;
        for (const c of document.querySelectorAll('canvas')) {
          const r = c.getBoundingClientRect();
          if (r.width * r.height > area) { area = r.width * r.height; best = r; }
        }
        return [Math.round(best.x), Math.round(best.y), Math.round(best.width), Math.round(best.height)];"""))


def crop(image: np.ndarray, box: tuple[int, int, int, int], ratio: float = 1.0) -> np.ndarray:
    x, y, w, h = (int(round(v * ratio)) for v in box)
    return image[y:y + h, x:x + w]


def chromium_version() -> str:
    try:
        out = subprocess.run([CHROMIUM, "--version"], capture_output=True, text=True, timeout=20).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    m = re.search(r"[\d.]+", out)
    return m.group(0) if m else out.strip()


def start_view(args: list[str], log_path, timeout: float = 60.0) -> tuple[subprocess.Popen, str]:
    """``vilc view ARGS`` as a process of its own (its own client id: it shares no lease with the caller),
    its output in ``log_path``; returns it and the URL it printed."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONUNBUFFERED"] = "1"
    log = open(log_path, "w")
    proc = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "view", *args], stdout=log,
                            stderr=subprocess.STDOUT, text=True, env=env)
    log.close()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        for line in open(log_path, errors="replace"):
            if line.startswith("http://"):
                return proc, line.strip()
        time.sleep(0.1)
    stop_view(proc)
    raise RuntimeError(f"vilc view printed no URL; its output ({log_path}):\n" + open(log_path).read()[-3000:])


def stop_view(proc: subprocess.Popen, timeout: float = 15.0) -> int:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode
