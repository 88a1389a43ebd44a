"""report.html in a real browser: `capture-solver demo` writes it, headless Chromium (the Debian
package, /usr/bin/chromium) loads it from a file URL with the network off, and the page must
raise no console error, make no request off the file system, hold the expected plots in every
section, and show something (pixel variance) in a screenshot of each section.

Chromium is driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`: fd 3 in,
fd 4 out, NUL-terminated JSON), so the test needs no port, no websocket library and no npm
package. `python test_report_html.py --write-docs DIR [summary] [timeline]` writes the README
screenshots of DIR's report.html into docs/ (the summary is compared loosely with the test's).
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from capture_harness.cli import CaptureSolver

#: Where the Debian package installs the browser (tests/run.sh installs it when absent).
CHROMIUM = Path(os.environ.get("CHROMIUM", "/usr/bin/chromium"))
#: Page width the report is designed for.
WIDTH_PX = 1280
#: Plots (`<svg class="plot">`) per section of the demo's page: calibration = per-camera
#: errors + rig top view; reconstruction = RMS vs CRLB, points per frame, camera contributions,
#: residual histogram, residuals per camera, σ histogram (the demo's points are anonymous, so
#: no σ per marker); labelling = the timeline; solve = marker error, worst markers, four joints.
EXPECTED_PLOTS = {
    "summary": 0,
    "calibration": 2,
    "reconstruction": 6,
    "labelling": 1,
    "solve": 6,
    "view3d": 0,
}
#: A section screenshot must be at least this far from blank: standard deviation of grey levels
#: and the share of pixels that are not background.
MIN_GREY_STD = 12.0
MIN_INK_SHARE = 0.02
#: The README's screenshots; the summary one is of `demo`'s page, so the test compares loosely.
DOCS = Path(__file__).resolve().parents[2] / "docs"
#: Largest mean grey difference (0–255, on thumbnails) from docs/report-summary.png: timings
#: and paths differ from run to run, a changed layout or an empty section does not pass.
MAX_SUMMARY_DIFFERENCE = 4.0
#: Each protocol call gets this long (seconds).
CALL_TIMEOUT_S = 30.0


class Browser:
    """Headless Chromium driven over `--remote-debugging-pipe`."""

    def __init__(self, binary: Path) -> None:
        self.profile = tempfile.mkdtemp(prefix="report-html-chromium-")
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()

        def wire_fds() -> None:
            # The browser reads commands on fd 3 and writes replies on fd 4. Duplicate above 10
            # first so that a pipe end already at 3 or 4 is not clobbered (and loses CLOEXEC).
            a = fcntl.fcntl(to_browser_r, fcntl.F_DUPFD, 10)
            b = fcntl.fcntl(from_browser_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        args = [
            str(binary),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--remote-debugging-pipe",
            f"--user-data-dir={self.profile}",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-default-apps",
            "--disable-extensions",
            "--metrics-recording-only",
            "--mute-audio",
            "--hide-scrollbars",
            "--force-device-scale-factor=1",
            # No name resolves: nothing off this machine can load even if something asks.
            "--host-resolver-rules=MAP * ~NOTFOUND",
            "about:blank",
        ]
        self.proc = subprocess.Popen(  # noqa: S603 (fixed arguments)
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(3, 4),
            preexec_fn=wire_fds,  # noqa: PLW1509 (no threads hold locks here yet)
        )
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._next_id = 0
        self._replies: dict[int, dict[str, Any]] = {}
        self.events: list[dict[str, Any]] = []
        self._inbox: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.session: str | None = None

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._from_browser, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                self._inbox.put(None)
                return
            buf += chunk
            while b"\0" in buf:
                msg, buf = buf.split(b"\0", 1)
                self._inbox.put(json.loads(msg))

    def _pump(self, until: float) -> bool:
        """Files one incoming message; False when the browser has gone or time is up."""
        try:
            msg = self._inbox.get(timeout=max(0.0, until - time.monotonic()))
        except queue.Empty:
            return False
        if msg is None:
            raise RuntimeError(f"chromium exited (status {self.proc.poll()})")
        if "id" in msg:
            self._replies[msg["id"]] = msg
        else:
            self.events.append(msg)
        return True

    def call(self, method: str, params: dict[str, Any] | None = None, *, browser: bool = False) -> dict:
        """Sends a command (to the page's session unless `browser`) and returns its result."""
        self._next_id += 1
        msg: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if not browser and self.session is not None:
            msg["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(msg).encode() + b"\0")
        until = time.monotonic() + CALL_TIMEOUT_S
        while self._next_id not in self._replies:
            if not self._pump(until):
                raise TimeoutError(f"{method}: no reply in {CALL_TIMEOUT_S} s")
        reply = self._replies.pop(self._next_id)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def wait_event(self, method: str, timeout_s: float = CALL_TIMEOUT_S) -> dict:
        until = time.monotonic() + timeout_s
        seen = 0
        while True:
            for e in self.events[seen:]:
                if e.get("method") == method:
                    return e
            seen = len(self.events)
            if not self._pump(until):
                raise TimeoutError(f"no {method} in {timeout_s} s")

    def open_page(self, url: str, width: int = WIDTH_PX, height: int = 900) -> None:
        """A fresh tab, offline, `width` px wide, navigated to `url` and loaded."""
        target = self.call("Target.createTarget", {"url": "about:blank"}, browser=True)["targetId"]
        self.session = self.call(
            "Target.attachToTarget", {"targetId": target, "flatten": True}, browser=True
        )["sessionId"]
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.call(f"{domain}.enable")
        self.call(
            "Network.emulateNetworkConditions",
            {"offline": True, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1},
        )
        self.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
        )
        self.events.clear()
        self.call("Page.navigate", {"url": url})
        self.wait_event("Page.loadEventFired")

    def evaluate(self, expression: str) -> Any:
        result = self.call(
            "Runtime.evaluate", {"expression": expression, "returnByValue": True, "awaitPromise": True}
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def screenshot(self, clip: dict[str, float]) -> np.ndarray:
        """A PNG of a page region (CSS px, document coordinates) as a BGR image."""
        shot = self.call(
            "Page.captureScreenshot",
            {"format": "png", "clip": {**clip, "scale": 1}, "captureBeyondViewport": True},
        )
        png = np.frombuffer(base64.b64decode(shot["data"]), np.uint8)
        image = cv2.imdecode(png, cv2.IMREAD_COLOR)
        assert image is not None, "screenshot is not a PNG"
        return image

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and error log entries seen so far."""
        out = []
        for e in self.events:
            method, params = e.get("method"), e.get("params", {})
            if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                args = params.get("args", [])
                out.append("console: " + " ".join(str(a.get("value", a.get("description"))) for a in args))
            elif method == "Runtime.exceptionThrown":
                d = params.get("exceptionDetails", {})
                out.append(f"exception: {d.get('text')} {d.get('exception', {}).get('description', '')}")
            elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
                entry = params["entry"]
                out.append(f"log: {entry.get('text')} {entry.get('url', '')}")
        return out

    def requests(self) -> list[str]:
        """URLs the page asked for."""
        return [
            e["params"]["request"]["url"]
            for e in self.events
            if e.get("method") == "Network.requestWillBeSent"
        ]

    def close(self) -> None:
        try:
            self.call("Browser.close", browser=True)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        for fd in (self._to_browser, self._from_browser):
            try:
                os.close(fd)
            except OSError:
                pass
        shutil.rmtree(self.profile, ignore_errors=True)


def _chromium() -> Path:
    if not (CHROMIUM.is_file() and os.access(CHROMIUM, os.X_OK)):
        pytest.fail(
            f"{CHROMIUM} not found: install the Debian package `chromium` (tests/run.sh does) "
            "or set CHROMIUM",
            pytrace=False,
        )
    return CHROMIUM


#: Reads every section's box, plot count and "not run" notes, and the 3D canvas before and
#: after moving the frame slider to its end.
PAGE_PROBE = """
(() => {
  const sections = [...document.querySelectorAll('main > section')].map(s => {
    const r = s.getBoundingClientRect();
    return {id: s.id, x: r.left + scrollX, y: r.top + scrollY, width: r.width, height: r.height,
            plots: s.querySelectorAll('svg.plot').length,
            notRun: [...s.querySelectorAll('.notrun')].map(n => n.textContent)};
  });
  const svgs = document.querySelectorAll('svg').length;
  const cv = document.getElementById('view3d-canvas');
  const slider = document.getElementById('view3d-frame');
  const before = cv ? cv.toDataURL() : '';
  let after = '';
  if (slider) {
    slider.value = slider.max;
    slider.dispatchEvent(new Event('input'));
    after = cv.toDataURL();
    slider.value = 0;
    slider.dispatchEvent(new Event('input'));
  }
  return {sections, svgs, canvas: !!cv, sliderMax: slider ? Number(slider.max) : -1,
          canvasChanged: before !== after, label: (document.getElementById('view3d-label') || {}).textContent,
          width: document.documentElement.scrollWidth};
})()
"""


def _ink(image: np.ndarray) -> tuple[float, float]:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float64)
    return float(grey.std()), float((grey < 235).mean())


@pytest.fixture(scope="module")
def demo_report(solver: CaptureSolver, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report-demo") / "demo-out"
    stdout = solver.run("demo", "--out", out)
    page = out / "report.html"
    assert page.is_file(), f"demo wrote no report.html:\n{stdout}"
    assert f"wrote {page}" in stdout, "demo does not say where it wrote report.html"
    return page


def test_demo_report_loads_offline_without_errors_with_every_section_drawn(demo_report: Path) -> None:
    size = demo_report.stat().st_size
    assert size < 5_000_000, f"report.html is {size} bytes"
    browser = Browser(_chromium())
    try:
        browser.open_page(demo_report.resolve().as_uri())
        probe = browser.evaluate(PAGE_PROBE)
        sections = {s["id"]: s for s in probe["sections"]}
        assert list(sections) == list(EXPECTED_PLOTS), f"sections {list(sections)}"
        for sid, want in EXPECTED_PLOTS.items():
            s = sections[sid]
            assert s["plots"] == want, f"{sid}: {s['plots']} plots, expected {want}"
            assert not s["notRun"], f"{sid} says not run: {s['notRun']}"
        assert probe["svgs"] == sum(EXPECTED_PLOTS.values())
        assert probe["canvas"] and probe["sliderMax"] > 10, probe
        assert probe["canvasChanged"], "the 3D view does not change with the frame slider"
        assert probe["width"] <= WIDTH_PX, f"page is {probe['width']} px wide at {WIDTH_PX} px"
        for sid, s in sections.items():
            assert s["height"] > 50, f"{sid} is {s['height']} px tall"
            clip = {k: s[k] for k in ("x", "y", "width", "height")}
            image = browser.screenshot(clip)
            std, ink = _ink(image)
            assert std > MIN_GREY_STD and ink > MIN_INK_SHARE, (
                f"{sid} looks blank: grey std {std:.1f}, ink share {ink:.3f}"
            )
        reference = cv2.imread(str(DOCS / "report-summary.png"), cv2.IMREAD_COLOR)
        assert reference is not None, f"{DOCS / 'report-summary.png'} is missing"
        summary = browser.screenshot(_summary_clip(browser))
        assert abs(summary.shape[0] - reference.shape[0]) <= 0.1 * reference.shape[0], (
            f"summary is {summary.shape[0]} px tall, the README's {reference.shape[0]} px"
        )
        difference = _looks_like(summary, reference)
        assert difference < MAX_SUMMARY_DIFFERENCE, (
            f"the summary differs from docs/report-summary.png by {difference:.1f} grey levels; if the "
            "page changed on purpose, regenerate it: python test_report_html.py --write-docs demo-out summary"
        )
        errors = browser.errors()
        assert not errors, "\n".join(errors)
        off_disk = [u for u in browser.requests() if not u.startswith(("file:", "data:", "about:"))]
        assert not off_disk, f"the page asked the network for {off_disk}"
    finally:
        browser.close()


def test_the_browser_check_catches_a_script_error_and_a_network_request(tmp_path: Path) -> None:
    """The harness above must be able to fail: a broken page trips both checks."""
    page = tmp_path / "broken.html"
    page.write_text(
        "<!DOCTYPE html><html><body><section id='s'>x</section>"
        "<img src='http://example.invalid/x.png'><script>notDefined();</script></body></html>"
    )
    browser = Browser(_chromium())
    try:
        browser.open_page(page.as_uri())
        assert any("notDefined" in e for e in browser.errors()), browser.errors()
        assert any(u.startswith("http://example.invalid") for u in browser.requests())
    finally:
        browser.close()


def _summary_clip(browser: Browser) -> dict[str, float]:
    """The page title, navigation, decimation note and summary section (the README's picture)."""
    box = browser.evaluate(
        "(() => { const r = document.getElementById('summary').getBoundingClientRect();"
        " return {bottom: r.bottom + scrollY}; })()"
    )
    return {"x": 0, "y": 0, "width": WIDTH_PX, "height": box["bottom"]}


def _timeline_clip(browser: Browser) -> dict[str, float]:
    """The labelling section's heading and timeline."""
    return browser.evaluate(
        "(() => { const r = document.querySelector('#labelling svg.plot').getBoundingClientRect();"
        f" return {{x: 0, y: r.top + scrollY - 40, width: {WIDTH_PX}, height: r.height + 50}}; }})()"
    )


def _looks_like(image: np.ndarray, reference: np.ndarray) -> float:
    """Mean absolute grey difference (0–255) after scaling both to a 320-px-wide thumbnail."""
    def thumb(im: np.ndarray) -> np.ndarray:
        grey = cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
        return cv2.resize(grey, (320, 320 * grey.shape[0] // grey.shape[1]), interpolation=cv2.INTER_AREA)

    a, b = thumb(image), thumb(reference)
    rows = min(a.shape[0], b.shape[0])
    return float(np.abs(a[:rows].astype(np.float64) - b[:rows].astype(np.float64)).mean())


def _write_docs(report: Path, docs: Path, which: tuple[str, ...] = ("summary", "timeline")) -> None:
    """Screenshots for the README (1280 px wide) of a report.html."""
    docs.mkdir(parents=True, exist_ok=True)
    browser = Browser(_chromium())
    try:
        browser.open_page(report.resolve().as_uri())
        clips = {"summary": _summary_clip, "timeline": _timeline_clip}
        for name in which:
            path = docs / f"report-{name}.png"
            image = browser.screenshot(clips[name](browser))
            ok = cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
            assert ok, f"could not write {path}"
            print(f"wrote {path}")
    finally:
        browser.close()


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "--write-docs":
        _write_docs(Path(sys.argv[2]) / "report.html", DOCS, tuple(sys.argv[3:]) or ("summary", "timeline"))
    else:
        sys.exit("usage: python test_report_html.py --write-docs OUTPUT_DIR [summary] [timeline]")
