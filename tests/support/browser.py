"""A real browser for the field view tests: Debian's ``chromium`` driven by Playwright for Python.

Playwright runs the *system* executable (``executable_path=/usr/bin/chromium``): ``playwright install``
downloads a browser of its own, which cannot be fetched on these machines and is never used.  Where
chromium is missing the browser tests are skipped with the command that installs it; with ``CI=true`` a
missing browser fails the test instead (CI must run them).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path(os.environ.get("ROCKAR_CHROMIUM", "/usr/bin/chromium"))
#: headless, no GPU, nothing that reaches the network (updates, sync, safe browsing, first-run pages)
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-default-apps",
    "--disable-dev-shm-usage",
]
INSTALL_HINT = "sudo apt-get install chromium chromium-driver (./scripts/bootstrap.sh does it when run as root)"


def require_browser() -> None:
    """Skip (or, with ``CI=true``, fail) when the system chromium or Playwright is missing."""
    missing = []
    if not CHROMIUM.is_file():
        missing.append(f"{CHROMIUM} not found")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright package is not installed (requirements.lock)")
    if missing:
        reason = f"browser tests need Debian's chromium: {'; '.join(missing)}. Install: {INSTALL_HINT}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true and the browser tests cannot run: {reason}")
        pytest.skip(reason)


@contextmanager
def chromium(viewport: tuple[int, int] = (1280, 800)) -> Iterator[tuple[Any, Any]]:
    """``(browser, context)``: a headless chromium with a fresh user-data directory, removed afterwards."""
    require_browser()
    from playwright.sync_api import sync_playwright

    profile = Path(tempfile.mkdtemp(prefix="rockar_chromium_"))
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                str(profile),
                executable_path=str(CHROMIUM),
                headless=True,
                args=CHROMIUM_ARGS,
                viewport={"width": viewport[0], "height": viewport[1]},
                offline=False,
            )
            try:
                yield context.browser, context
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


#: contrast ratio (WCAG 2) of every visible text element against the first opaque background behind it
CONTRAST_JS = """
() => {
  const parse = (c) => { const m = c.match(/rgba?\\(([^)]+)\\)/); if (!m) return null;
    const p = m[1].split(',').map(Number); return {r: p[0], g: p[1], b: p[2], a: p.length > 3 ? p[3] : 1}; };
  const f = (v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : Math.pow((v + 0.055) / 1.055, 2.4); };
  const lum = (c) => {
    return 0.2126 * f(c.r) + 0.7152 * f(c.g) + 0.0722 * f(c.b); };
  const bgOf = (el) => { for (let e = el; e; e = e.parentElement) {
    const c = parse(getComputedStyle(e).backgroundColor);
    if (c && c.a >= 0.99) return c; } return {r: 255, g: 255, b: 255, a: 1}; };
  const out = [];
  for (const el of document.querySelectorAll('body *')) {
    const own = [...el.childNodes].some((n) => n.nodeType === 3 && n.textContent.trim());
    if (!own || el.offsetParent === null && getComputedStyle(el).position !== 'fixed') continue;
    const r = el.getBoundingClientRect(); if (r.width === 0 || r.height === 0) continue;
    const fg = parse(getComputedStyle(el).color), bg = bgOf(el);
    const l1 = lum(fg), l2 = lum(bg);
    out.push({id: el.id || el.tagName + ':' + el.textContent.trim().slice(0, 20),
              ratio: (Math.max(l1, l2) + 0.05) / (Math.min(l1, l2) + 0.05)});
  }
  return out;
}
"""

#: size of every visible control (buttons, inputs) [CSS px]
TARGETS_JS = """
() => [...document.querySelectorAll('button, input')].filter((e) => e.offsetParent !== null).map((e) => {
  const r = e.getBoundingClientRect(); return {id: e.id || e.textContent.trim(), w: r.width, h: r.height}; })
"""
