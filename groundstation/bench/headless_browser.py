"""A headless Chromium holding a dashboard page open: ``bench --only dashboard`` and the browser
tests use the same browser and flags.

``python -m groundstation.bench.headless_browser URL`` opens URL in Debian's Chromium (driven by
Playwright with the system browser; ``playwright install`` is never used), waits until the viser
client is connected, prints ``connected <monotonic time>`` on stdout, and keeps the page open
until its stdin closes (or ``--max-s``). The bench runs it as its own process at normal priority,
so the browser competes for the CPU exactly as an operator's browser on the same laptop would.

WebGL: headless Chromium renders through ANGLE on SwiftShader (software); the flag
``--enable-unsafe-swiftshader`` keeps that fallback allowed in Chromium versions that stop
enabling it by default.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
"""Debian's Chromium (tests/browser/setup.sh installs it)."""

LAUNCH_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
)
"""Chromium flags for a headless dashboard client."""

CONNECTED_TEXT = "You are client"
"""Shown by the dashboard's panel once this browser's viser client has its id."""

MISSING_BROWSER = (
    f"{CHROMIUM} is missing: the dashboard in a browser needs Debian's chromium "
    "(run `sh tests/browser/setup.sh`, i.e. apt-get install -y chromium)"
)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("url")
    p.add_argument("--max-s", type=float, default=600.0, help="close after this long at most")
    p.add_argument("--connect-timeout-s", type=float, default=90.0)
    args = p.parse_args(argv)
    if not CHROMIUM.exists():
        print(MISSING_BROWSER, file=sys.stderr)
        return 1
    try:
        from playwright.sync_api import Error as PlaywrightError
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("playwright is missing: pip install -e '.[dev]'", file=sys.stderr)
        return 1
    stdin_closed = threading.Event()

    def watch_stdin() -> None:
        sys.stdin.read()
        stdin_closed.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=list(LAUNCH_ARGS))
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(args.url)
            page.get_by_text(CONNECTED_TEXT).wait_for(timeout=1e3 * args.connect_timeout_s)
            print(f"connected {time.monotonic():.6f}", flush=True)
            deadline = time.monotonic() + args.max_s
            # The page keeps rendering in Chromium's own processes; this one only waits.
            while not stdin_closed.is_set() and time.monotonic() < deadline:
                page.wait_for_timeout(250)
        except PlaywrightError as exc:
            print(f"browser: {str(exc).splitlines()[0]}", file=sys.stderr)
            return 1
        finally:
            browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
