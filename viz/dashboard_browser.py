"""A real headless Chromium that opens a dashboard, waits for its scene and takes a screenshot.

Driven through the Chrome DevTools Protocol (CDP) over a websocket (``websockets`` comes with
viser), so the page's console errors and uncaught exceptions are collected, not guessed from
logs. The launch flags work offline and without a GPU: WebGL runs on SwiftShader.

Typical use::

    shot = capture(url, Path("out/dash.png"), ready=lambda: bool(server.get_clients()))
    assert not shot.console_errors and shot.pixel_std > 5
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchref.exceptions import BrowserError

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-dev-shm-usage",
    # WebGL without a GPU: ANGLE on SwiftShader (software Vulkan).
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--hide-scrollbars",
    "--mute-audio",
)
"""Flags of every launch; a fresh ``--user-data-dir`` and the debugging port are added."""

# Console messages that are not page errors: the viser client warns that WebGL runs in software,
# which is exactly the headless SwiftShader set-up chosen above.
BENIGN_CONSOLE = ("Software WebGL", "GPU stall due to ReadPixels", "favicon.ico")

# Removes viser's "Software WebGL rendering detected" toast so screenshots show the scene.
_HIDE_SOFTWARE_GL_TOAST = """
(() => {
  let hidden = 0;
  for (const el of document.querySelectorAll('body *')) {
    if (el.childElementCount !== 0) continue;
    if (!(el.textContent || '').startsWith('Software WebGL')) continue;
    let box = el;
    for (let up = el.parentElement; up && up !== document.body; up = up.parentElement) {
      const r = up.getBoundingClientRect();
      if (r.width > 480 || r.height > 240) break;
      box = up;
    }
    box.style.visibility = 'hidden';
    hidden += 1;
  }
  return hidden;
})()
"""


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome executable, or None (``$CHROMIUM`` wins when set)."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class Screenshot:
    """What one headless page visit produced.

    Attributes:
        path: The PNG written.
        console_errors: Console errors, uncaught exceptions and error log entries of the page
            (benign software-GL notices removed).
        pixel_std: Standard deviation of the screenshot's grey values (0 for a blank image).
        image: The screenshot as RGB(A) uint8 pixels. Shape: (H, W, C).
    """

    path: Path
    console_errors: list[str] = field(default_factory=list)
    pixel_std: float = 0.0
    image: np.ndarray | None = None


class _Cdp:
    """Minimal synchronous CDP client: send a command, wait for its reply, buffer events."""

    def __init__(self, ws_url: str) -> None:
        from websockets.sync.client import connect

        self._ws = connect(ws_url, max_size=64 * 1024 * 1024, open_timeout=20)
        self._ids = itertools.count(1)
        self.events: list[dict] = []

    def call(self, method: str, timeout_s: float = 30.0, **params) -> dict:
        msg_id = next(self._ids)
        self._ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError(f"CDP call {method} timed out after {timeout_s} s")
            msg = json.loads(self._ws.recv(timeout=left))
            if msg.get("id") == msg_id:
                if "error" in msg:
                    raise BrowserError(f"CDP call {method} failed: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)

    def pump(self, duration_s: float) -> None:
        """Collect events for ``duration_s`` seconds."""
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = json.loads(self._ws.recv(timeout=left))
            except TimeoutError:
                return
            if "method" in msg:
                self.events.append(msg)

    def close(self) -> None:
        self._ws.close()


def _console_errors(events: list[dict]) -> list[str]:
    errors = []
    for ev in events:
        method, p = ev.get("method"), ev.get("params", {})
        text = None
        if method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"])
        elif method == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            text = d.get("exception", {}).get("description") or d.get("text", "exception")
        elif method == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            text = p["entry"].get("text", "") + " " + p["entry"].get("url", "")
        if text is not None and not any(b in text for b in BENIGN_CONSOLE):
            errors.append(text.strip())
    return errors


def _read_devtools_port(profile: Path, proc: subprocess.Popen, timeout_s: float) -> int:
    marker = profile / "DevToolsActivePort"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise BrowserError(f"chromium exited early with code {proc.returncode}")
        if marker.exists():
            lines = marker.read_text().splitlines()
            if lines and lines[0].strip().isdigit():
                return int(lines[0])
        time.sleep(0.05)
    raise BrowserError(f"chromium did not open its DevTools port within {timeout_s} s")


def _page_ws_url(port: int, timeout_s: float) -> str:
    import urllib.request

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
            targets = json.loads(r.read())
        pages = [t for t in targets if t.get("type") == "page"]
        if pages:
            return pages[0]["webSocketDebuggerUrl"]
        time.sleep(0.1)
    raise BrowserError("chromium opened no page target")


class HeadlessChromium:
    """One headless Chromium process for one or more page visits (a context manager).

    Visiting several dashboards in one browser is faster than one browser each: SwiftShader
    compiles the scene's shaders on the first frame (most of a visit's time here) and the GPU
    process keeps them.

    Args:
        width: Viewport width in CSS pixels.
        height: Viewport height in CSS pixels.
        timeout_s: Limit for launching and for each CDP call.

    Raises:
        BrowserError: no Chromium is installed or it failed to start.
    """

    def __init__(self, width: int = 1280, height: int = 800, timeout_s: float = 60.0) -> None:
        exe = find_chromium()
        if exe is None:
            raise BrowserError("no chromium found: install Debian's `chromium` (`make browser`)")
        self.width, self.height, self.timeout_s = width, height, timeout_s
        self._profile = Path(tempfile.mkdtemp(prefix="torchref-chromium-"))
        cmd = [
            exe,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={self._profile}",
            "--remote-debugging-port=0",
            f"--window-size={width},{height}",
            "about:blank",
        ]
        self._proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self._cdp: _Cdp | None = None
        try:
            port = _read_devtools_port(self._profile, self._proc, timeout_s)
            self._cdp = _Cdp(_page_ws_url(port, timeout_s))
            for domain in ("Runtime", "Log", "Page"):
                self._cdp.call(f"{domain}.enable")
            self._cdp.call(
                "Emulation.setDeviceMetricsOverride",
                width=width,
                height=height,
                deviceScaleFactor=1,
                mobile=False,
            )
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def screenshot(
        self,
        url: str,
        out_path: Path,
        *,
        ready: Callable[[], bool] | None = None,
        settle_s: float = 3.0,
        stable_s: float = 45.0,
        hide_software_gl_notice: bool = True,
    ) -> Screenshot:
        """Open ``url``, wait for the scene and save a PNG screenshot.

        Args:
            url: Page to open (a dashboard's :func:`~viz.dashboard_server.server_url`).
            out_path: Where the PNG goes (parent folders are created).
            ready: Polled after navigation until it returns True (e.g. "the server sees a
                client"); the page then gets ``settle_s`` more seconds to draw.
            settle_s: Seconds between ``ready`` and the first screenshot.
            stable_s: Then screenshots are retaken every second until two in a row agree
                (viser fades new scenes in, slowly under software WebGL), at most this long.
            hide_software_gl_notice: Hide viser's "software WebGL" toast first.

        Returns:
            The :class:`Screenshot` with the console errors seen during this visit.

        Raises:
            BrowserError: ``ready`` never held within the timeout, or a CDP call failed.
        """
        cdp = self._cdp
        if cdp is None:
            raise BrowserError("the browser is closed")
        out_path = Path(out_path)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        cdp.events.clear()
        cdp.call("Page.navigate", url=url)
        deadline = time.monotonic() + self.timeout_s
        while ready is not None and not ready():
            if time.monotonic() > deadline:
                raise BrowserError(f"the page at {url} never became ready in {self.timeout_s} s")
            cdp.pump(0.1)
        cdp.pump(settle_s)
        if hide_software_gl_notice:
            cdp.call("Runtime.evaluate", expression=_HIDE_SOFTWARE_GL_TOAST)
            cdp.pump(0.5)
        png = _stable_screenshot(cdp, stable_s, self.timeout_s)
        out_path.write_bytes(png)
        image = _read_png(out_path)
        grey = image[..., :3].astype(np.float64).mean(axis=-1)
        return Screenshot(out_path, _console_errors(cdp.events), float(grey.std()), image)

    def close(self) -> None:
        """Close the DevTools connection, end the browser and delete its profile."""
        if self._cdp is not None:
            self._cdp.close()
            self._cdp = None
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=10)
        shutil.rmtree(self._profile, ignore_errors=True)


def capture(
    url: str,
    out_path: Path,
    *,
    width: int = 1280,
    height: int = 800,
    ready: Callable[[], bool] | None = None,
    settle_s: float = 3.0,
    stable_s: float = 45.0,
    timeout_s: float = 60.0,
) -> Screenshot:
    """One page visit in a fresh :class:`HeadlessChromium` (see
    :meth:`HeadlessChromium.screenshot` for the arguments)."""
    with HeadlessChromium(width, height, timeout_s) as browser:
        return browser.screenshot(url, out_path, ready=ready, settle_s=settle_s, stable_s=stable_s)


def _stable_screenshot(cdp: _Cdp, stable_s: float, timeout_s: float) -> bytes:
    """PNG bytes of the page once two screenshots a second apart differ by < 0.5 grey levels."""
    deadline = time.monotonic() + stable_s
    last_img = None
    while True:
        data = cdp.call("Page.captureScreenshot", format="png", timeout_s=timeout_s)["data"]
        png = base64.b64decode(data)
        img = _decode_png(png)
        same = last_img is not None and img.shape == last_img.shape
        if same and np.abs(img - last_img).mean() < 0.5:
            return png
        if time.monotonic() > deadline:
            return png
        last_img = img
        cdp.pump(1.0)


def _decode_png(png: bytes) -> np.ndarray:
    import io

    import matplotlib.image

    img = matplotlib.image.imread(io.BytesIO(png), format="png")
    return (np.asarray(img)[..., :3] * 255.0).round()


def _read_png(path: Path) -> np.ndarray:
    import matplotlib.image

    img = matplotlib.image.imread(str(path))
    return (np.asarray(img) * 255.0).round().astype(np.uint8) if img.dtype != np.uint8 else img
