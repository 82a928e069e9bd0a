"""Browser tests of the dashboard: a real ``foamlab serve`` and Debian's headless Chromium.

CI installs Chromium (``apt-get install -y chromium``) and playwright (the ``test`` extra);
``playwright install`` is not used. Without them these tests fail with a message saying so.
Screenshots go to ``test-artifacts/browser/`` (gitignored).
"""

from __future__ import annotations

import atexit
import os
import shutil
from pathlib import Path

import pytest

from foamlab.scene.presets import get_preset
from foamlab.service.launcher import LabProcess

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts" / "browser"
CHROMIUM = os.environ.get("FOAMLAB_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking"]
# Chromium's own chatter (software GL on a headless machine), not the page's
IGNORED_CONSOLE = ("GPU stall due to ReadPixels", "GL Driver Message", "WebGL")


def tiny_scene(n: int = 150, n_below: int = 60, **extra) -> dict:
    s = get_preset("quick")
    s.update({"n": n, "name": f"tiny n={n}", **extra})
    s["stages"][2]["until"]["n_below"] = n_below
    return s


def long_scene() -> dict:
    """Minutes of work: always cancelled."""
    s = get_preset("quick")
    s.update(n=1500, name="long", seed=2)
    s["stages"][2]["until"] = {"n_below": 5, "t_star": 10_000}
    return s


def chromium_path() -> str:
    path = shutil.which(CHROMIUM) or (CHROMIUM if Path(CHROMIUM).is_file() else None)
    if not path:
        pytest.fail(f"Chromium not found at {CHROMIUM}: the browser tests need Debian's "
                    "Chromium (`apt-get install -y chromium` as root; or set FOAMLAB_CHROMIUM)",
                    pytrace=False)
    return path


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    data = tmp_path_factory.mktemp("browserlab") / "data"
    server = LabProcess(data, workers=2, env={"FOAMLAB_MAX_N": "20000"},
                        log_path=data.parent / "server.log").start()
    yield server
    server.stop()


_SHARED: dict = {}


def shared_browser():
    """One headless Chromium per test session (a second sync Playwright cannot start while
    one runs); also used by tests/test_report.py. Stopped at exit."""
    if "browser" not in _SHARED:
        path = chromium_path()
        try:
            from playwright.sync_api import sync_playwright
        except ImportError:
            pytest.fail("playwright is not installed: pip install playwright (the test extra); "
                        "do not run `playwright install`, the tests drive /usr/bin/chromium",
                        pytrace=False)
        pw = sync_playwright().start()
        _SHARED["pw"] = pw
        _SHARED["browser"] = pw.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        atexit.register(_stop_shared)
    return _SHARED["browser"]


def _stop_shared():
    b, pw = _SHARED.pop("browser", None), _SHARED.pop("pw", None)
    if b is not None:
        b.close()
    if pw is not None:
        pw.stop()


@pytest.fixture(scope="session")
def browser():
    yield shared_browser()
    _stop_shared()


class Console:
    def __init__(self):
        self.errors: list[str] = []
        self.failed: list[str] = []  # "STATUS METHOD URL" of the responses of 400 and above

    def on_console(self, msg):
        if msg.type in ("error", "warning") and not any(s in msg.text for s in IGNORED_CONSOLE):
            if msg.type == "error":
                text = f"console.{msg.type}: {msg.text}"
                if "Failed to load resource" in msg.text and self.failed:
                    text += f" [{self.failed[-1]}]"  # the browser's message names no URL
                self.errors.append(text)

    def on_response(self, resp):
        if resp.status >= 400:
            self.failed.append(f"{resp.status} {resp.request.method} {resp.url}")

    def on_error(self, exc):
        self.errors.append(f"page error: {exc}")


@pytest.fixture()
def page(browser, request):
    ctx = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    pg = ctx.new_page()
    pg.set_default_timeout(20_000)
    console = Console()
    pg.on("response", console.on_response)
    pg.on("console", console.on_console)
    pg.on("pageerror", console.on_error)
    pg.console = console
    yield pg
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        pg.screenshot(path=str(ARTIFACTS / f"{request.node.name}-end.png"))
    except Exception:  # noqa: BLE001 - a failed last screenshot must not hide the result
        pass
    ctx.close()


def shot(pg, name: str, **kw) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    pg.screenshot(path=str(path), **kw)
    return path
