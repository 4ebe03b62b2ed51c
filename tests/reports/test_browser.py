"""The report opens in headless Chromium: the page loads, every image loads, the console is clean.

Chromium is driven over the DevTools protocol (its own console: exceptions, ``console.error``,
failed resource loads); ``.ci/run`` installs Debian's ``chromium`` where it is missing, and the
test skips with the reason where no browser can be started. The harness is checked to fail on a
page with a broken image and a script error.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.reports.test_html import _result_set
from tests.reports.test_summary import _run_folder
from vslam.cli.main import main
from vslam.io import write_trajectory

websocket = pytest.importorskip("websocket", reason="websocket-client not installed (dev extra)")

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-port=0")
START_TIMEOUT_S = 30.0


def _chromium_binary() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@dataclass
class PageLoad:
    """What the browser saw: load completion, each image's state, every console error."""

    loaded: bool
    title: str
    images: list[dict[str, Any]]
    errors: list[str] = field(default_factory=list)


class Browser:
    """One headless Chromium process and a DevTools websocket to its first page."""

    def __init__(self, binary: str, profile: Path) -> None:
        self.log = profile.parent / "chromium.log"
        self._log_f = self.log.open("wb")
        self.proc = subprocess.Popen([binary, *FLAGS, f"--user-data-dir={profile}",
                                      "about:blank"], stdout=self._log_f,
                                     stderr=subprocess.STDOUT)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + START_TIMEOUT_S
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                tail = self.log.read_text(errors="replace")[-400:]
                pytest.skip(f"chromium did not start its DevTools endpoint: {tail!r}")
            time.sleep(0.05)
        port = int(port_file.read_text().splitlines()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            targets = json.load(r)
        page = next(t for t in targets if t.get("type") == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=30,
                                              suppress_origin=True)
        self._id = 0

    def send(self, method: str, **params: Any) -> int:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        return self._id

    def events(self, until: float) -> Iterator[dict[str, Any]]:
        """Messages until the deadline (monotonic seconds)."""
        while time.monotonic() < until:
            self.ws.settimeout(max(until - time.monotonic(), 0.01))
            try:
                yield json.loads(self.ws.recv())
            except websocket.WebSocketTimeoutException:
                return

    def open(self, url: str, timeout: float = 30.0, settle: float = 0.5) -> PageLoad:
        """Navigate, wait for the load event (+ ``settle`` s), report images and console errors."""
        errors: list[str] = []
        for m in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.send(m)
        self.send("Page.navigate", url=url)
        loaded = False
        end = time.monotonic() + timeout
        for msg in self.events(end):
            errors += _console_errors(msg)
            if msg.get("method") == "Page.loadEventFired":
                loaded = True
                end = time.monotonic() + settle
                break
        if loaded:
            for msg in self.events(end):
                errors += _console_errors(msg)
        probe = ("JSON.stringify({title: document.title, ready: document.readyState,"
                 " images: Array.from(document.images).map(i => ({src: i.getAttribute('src'),"
                 " ok: i.complete && i.naturalWidth > 0, w: i.naturalWidth}))})")
        # A load event left over from an earlier navigation can arrive first: probe until the
        # document this navigation opened is complete (or the timeout passes).
        result: dict[str, Any] = {}
        until = time.monotonic() + timeout
        while time.monotonic() < until:
            rid = self.send("Runtime.evaluate", expression=probe, returnByValue=True)
            for msg in self.events(until):
                errors += _console_errors(msg)
                if msg.get("id") == rid:
                    result = json.loads(msg["result"]["result"]["value"])
                    break
            if not loaded or result.get("ready") == "complete":
                break
            time.sleep(0.05)
        return PageLoad(loaded and result.get("ready") == "complete", result.get("title", ""),
                        result.get("images", []), errors)

    def close(self) -> None:
        if getattr(self, "ws", None) is not None:
            self.ws.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log_f.close()


def _console_errors(msg: dict[str, Any]) -> list[str]:
    """Console errors in one DevTools message: exceptions, console.error, failed loads."""
    method, p = msg.get("method"), msg.get("params", {})
    if method == "Runtime.exceptionThrown":
        d = p.get("exceptionDetails", {})
        return [f"exception: {d.get('exception', {}).get('description') or d.get('text')}"]
    if method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
        return ["console." + p["type"] + ": "
                + " ".join(str(a.get("value", a.get("description"))) for a in p.get("args", []))]
    if method == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
        e = p["entry"]
        return [f"log: {e.get('text')} {e.get('url', '')}".strip()]
    return []


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Browser]:
    binary = _chromium_binary()
    if binary is None:
        pytest.skip("chromium not installed (.ci/run installs Debian's chromium as root)")
    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    b = Browser(binary, profile)
    try:
        yield b
    finally:
        b.close()


def test_report_loads_with_every_image_and_a_clean_console(tmp_path: Path,
                                                            browser: Browser) -> None:
    _result_set(tmp_path)
    short = tmp_path / "short_run"  # a run too short to align: its figures become notes
    _run_folder(short)
    from tests.reports.test_summary import _line

    write_trajectory(_line(60, 5)[:2], short / "frames.tum", "tum")
    out = tmp_path / "report"
    assert main(["report", str(tmp_path), "--out", str(out)]) == 0
    page = browser.open((out / "index.html").resolve().as_uri())
    assert page.loaded and page.title == "vslam-workbench report"
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert sorted(Path(i["src"]).name for i in page.images) == pngs and len(pngs) >= 6
    broken = [i["src"] for i in page.images if not i["ok"]]
    assert not broken, f"images that did not load: {broken}"
    assert page.errors == []


def test_harness_sees_a_broken_image_and_a_script_error(tmp_path: Path,
                                                        browser: Browser) -> None:
    (tmp_path / "bad.html").write_text(
        "<!doctype html><html><head><title>bad</title><link rel='icon' href='data:,'></head>"
        "<body><img src='figures/nope.png'><script>undefinedFunction();</script></body></html>")
    page = browser.open((tmp_path / "bad.html").resolve().as_uri())
    assert page.loaded and page.title == "bad"
    assert [i["ok"] for i in page.images] == [False]
    assert any("undefinedFunction" in e for e in page.errors), page.errors
    assert any("nope.png" in e or "ERR_FILE_NOT_FOUND" in e for e in page.errors), page.errors
