"""Headless Chromium for the browser tests: Debian's /usr/bin/chromium driven by playwright (no download).

Without Chromium a browser test is skipped on a workstation but fails under CI=true, like the PostgreSQL
tests: CI must never pass by running nothing."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--no-first-run"]
SCREENSHOTS = Path(__file__).resolve().parents[2] / "docs" / "screenshots"


def require_chromium() -> None:
    if not Path(CHROMIUM).exists():
        msg = f"the browser tests need Debian's chromium at {CHROMIUM} (apt-get install chromium)"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)


def launch(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)


@pytest.fixture(scope="module")
def browser():
    require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


def screenshots_wanted() -> bool:
    """Screenshots are renewed in docs/ only when asked for, so a test run leaves the tree as it was."""
    return os.environ.get("NTARS_SCREENSHOTS") == "1"


def shots_dir(tmp_path: Path) -> Path:
    """Where a test's screenshots go: docs/screenshots when NTARS_SCREENSHOTS=1, else the test's temporary
    directory (the page is still rendered and shot)."""
    if screenshots_wanted():
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        return SCREENSHOTS
    return tmp_path


def post_disposition_from_page(page, run_id: str, kind: str = "scrap",
                               justification: str = "operator tries anyway") -> int:
    """What the disposition form would send, sent from the page's own session (cookie and CSRF header):
    the HTTP status the server answers."""
    return page.evaluate("""async ([id, kind, justification]) => {
        const r = await fetch(`/api/v1/runs/${id}/dispositions`, {method: "POST", credentials: "same-origin",
            headers: {"Content-Type": "application/json", "X-CSRF-Token": csrfToken()},
            body: JSON.stringify({kind, justification})});
        return r.status; }""", [run_id, kind, justification])


def wait_js(page, expression: str, timeout: float = 30_000) -> None:
    """`page.wait_for_function`, for pages with a content security policy: Playwright's polling predicate is
    an eval() the pages' CSP (no 'unsafe-eval', web/headers.py) refuses, while page.evaluate is not subject to
    it. Polls `expression` until it is truthy; timeout in milliseconds, like Playwright's."""
    import time

    deadline = time.monotonic() + timeout / 1000
    while not page.evaluate(f"!!({expression})"):  # a boolean: an element itself would not serialise
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {timeout / 1000:g} s for {expression}")
        time.sleep(0.05)
