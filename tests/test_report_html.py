"""The study page: every supported table and figure, self-contained, rendered in headless Chromium."""

import html
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.frames_helpers import synthetic_study
from varstudy.report.html import write_study_page
from varstudy.report.study import FIGURES, Options, StudyData

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# Counts the page's images and the ones that did not decode; the result lands on <body data-images>.
PROBE = ("<script>window.addEventListener('load',()=>{const imgs=[...document.images];"
         "const bad=imgs.filter(i=>!(i.complete&&i.naturalWidth>0)).length;"
         "document.body.setAttribute('data-images',imgs.length+':'+bad)})</script>")


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("site")
    return write_study_page(synthetic_study(seeds=6, tasks=("walker_walk",)), directory, Options(reps=30))


def test_page_holds_every_supported_item_inline(page):
    text = page.read_text()
    images = re.findall(r'<img alt="([^"]+)" src="data:image/png;base64,', text)
    assert images == list(FIGURES)  # the synthetic study supports every figure
    for title in ("table ideas", "table rel-std", "table eval-variance", "reliability", "seeds needed",
                  "outliers", "compare both_pnorm vs baseline"):
        assert f"<h2>{title}</h2>" in text
    assert "http://" not in text and "https://" not in text  # self-contained
    assert "<b>" in text  # the best values are bold


def test_page_lists_what_it_left_out(tmp_path):
    study = synthetic_study(seeds=3, traces=False, pairs=False)
    bare = StudyData(study.name, study.runs, study.evals, study.episodes, None)
    text = html.unescape(write_study_page(bare, tmp_path, Options(reps=30)).read_text())
    assert "<h2>not included</h2>" in text
    assert "figure grid: study 'synthetic' has no traces" in text
    assert "figure reseed: no runs share init_seed and data_seed" in text


def browse(page: Path, tmp_path: Path) -> tuple[str, str, Path]:
    probe = tmp_path / f"probe-{page.name}"
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    shot = tmp_path / f"{page.stem}.png"
    command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run",
               f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
               "--virtual-time-budget=5000", "--window-size=1400,1000", f"--screenshot={shot}",
               "--dump-dom", probe.as_uri()]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, check=True)
    console = [line for line in result.stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]
    return result.stdout, "\n".join(console), shot


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (scripts/test.sh installs the "
                                             "Debian package `chromium`)")
def test_page_renders_in_headless_chromium(page, tmp_path):
    dom, console, shot = browse(page, tmp_path)
    assert f'data-images="{len(FIGURES)}:0"' in dom  # every image loaded
    assert console == ""  # no console errors (any console output at all, the page has no script)
    assert shot.read_bytes()[:4] == b"\x89PNG" and shot.stat().st_size > 20_000
    # the checks can fail: a broken image and a console error are both caught
    broken = tmp_path / "broken.html"
    broken.write_text('<!DOCTYPE html><html><body><img src="data:image/png;base64,AAAA">'
                      '<script>console.error("boom")</script></body></html>')
    dom, console, _ = browse(broken, tmp_path)
    assert 'data-images="1:1"' in dom and "boom" in console
