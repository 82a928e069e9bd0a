"""Open a self-contained page in the shared browser, offline, collecting console errors."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from tests.browser.conftest import IGNORED_CONSOLE, shared_browser


@contextmanager
def offline_page(path: Path, errors: list[str]):
    """The page at ``path`` once its script has run (``body.dataset.ready``), with no
    network; console errors and page errors go to ``errors``."""
    ctx = shared_browser().new_context(viewport={"width": 1280, "height": 800}, offline=True)
    try:
        pg = ctx.new_page()
        pg.on("console", lambda m: m.type == "error" and not any(
            s in m.text for s in IGNORED_CONSOLE) and errors.append(m.text))
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(Path(path).as_uri())
        pg.wait_for_function("document.body.dataset.ready === '1'", timeout=30_000)
        yield pg
    finally:
        ctx.close()
