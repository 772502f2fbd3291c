"""`varstudy serve` in a real Chromium (Debian's package, driven by Playwright with executable_path)
while a real `varstudy submit` of the smoke study trains: the study page's count of done runs rises
without a reload, and a run page draws its curve. Real Ray, real dm-control, the real agent."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

from tests.scheduler_support import free_port, submit_process, varstudy_process, wait_for
from varstudy.store import Store

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SHOT = os.environ.get("VARSTUDY_SERVE_SCREENSHOT")  # also save the study page there (docs/serve-study.png)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (scripts/test.sh installs the Debian package)"
)


def _study_exists(url: str) -> bool:
    try:
        store = Store.open(url, create=False, read_only=True)
    except Exception:  # noqa: BLE001 - the submit has not written the schema yet
        return False
    try:
        return "smoke" in store.study_names()
    finally:
        store.close()


def _stop(process: subprocess.Popen, sig: int = signal.SIGINT) -> str:
    if process.poll() is None:
        process.send_signal(sig)
    out, _ = process.communicate(timeout=120)
    return out.decode(errors="replace") if out else ""


def test_the_study_page_follows_a_running_submit(local_ray, tmp_path: Path) -> None:
    playwright = pytest.importorskip("playwright.sync_api")
    url, artifacts = f"sqlite:///{tmp_path / 'varstudy.db'}", tmp_path / "artifacts"
    submit = submit_process(url, artifacts, local_ray)
    serve = None
    try:
        wait_for(lambda: _study_exists(url) or submit.poll() is not None, 300, "the submit's study")
        assert submit.poll() is None, _stop(submit)
        serve = varstudy_process("serve", "--db", url, "--port", str(free_port()))
        line = serve.stdout.readline().decode()  # type: ignore[union-attr]
        address = line.split()[2]
        assert address.startswith("http://127.0.0.1:"), line
        with playwright.sync_playwright() as driver:
            browser = driver.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1300, "height": 1000})
            problems: list[str] = []
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on("request", lambda r: problems.append(f"left the server: {r.url}")
                    if not r.url.startswith(address) else None)
            page.goto(f"{address}study/smoke")
            page.evaluate("window.notReloaded = true")  # gone if the page reloads
            done = lambda: int(page.inner_text('[data-count="done"]'))  # noqa: E731
            first = done()
            assert first < 4, "the smoke study finished before the page opened"
            count = "Number(document.querySelector('[data-count=\"done\"]').textContent)"
            page.wait_for_function(f"{count} > {first}", timeout=600_000, polling=500)
            assert page.evaluate("window.notReloaded") is True
            page.wait_for_selector("#curves .main-svg", timeout=60_000)  # Plotly drew the curves
            page.wait_for_function("document.querySelectorAll('#runs-table a').length === 4", timeout=60_000)
            if SHOT:
                page.wait_for_selector("#tables .grid", timeout=60_000)
                page.screenshot(path=SHOT, full_page=False)
            href = page.locator("#runs-table tr", has_text="done").locator("a").first.get_attribute("href")
            page.goto(f"{address.rstrip('/')}{href}")
            page.wait_for_selector("#curve .main-svg", timeout=60_000)
            points = page.get_attribute("#curve", "data-points")
            assert points is not None and int(points) >= 2  # evaluations at frames 0, 1,000, 2,000
            assert page.inner_text('[data-field="status"]') == "done"
            browser.close()
        assert problems == []
    finally:
        if serve is not None:
            assert "Traceback" not in _stop(serve)
        _stop(submit)
    assert _study_exists(url)

