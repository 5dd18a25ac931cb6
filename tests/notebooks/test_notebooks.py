"""Every notebook passes `marimo check`, runs headless without a failing cell, and the
labels notebook renders in a real browser with its counts table and the rerun viewer."""

import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.py"))
MARIMO = Path(sys.executable).with_name("marimo")
ARTIFACTS = REPO / "test-artifacts"


def env():
    out = dict(os.environ)
    out.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    return out


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.name)
def test_marimo_check(notebook):
    result = subprocess.run(
        [str(MARIMO), "check", "--strict", str(notebook)], capture_output=True, text=True, env=env()
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.name)
def test_runs_headless_without_errors(notebook, tmp_path):
    out = tmp_path / f"{notebook.stem}.html"
    result = subprocess.run(
        [str(MARIMO), "export", "html", str(notebook), "-o", str(out)],
        capture_output=True,
        text=True,
        env=env(),
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    page = out.read_text()
    if notebook.stem == "labels":
        assert "counts per reason" in page and "Counts per reason" in page
    if notebook.stem == "detection":
        # Rendered outputs (the page also holds the source, so match the formatted values).
        assert re.search(r"COCO AP above score 0\.30: AP \d\.\d{3}", page)
        assert re.search(r"Frame \d+: \d+ true positives, \d+ false positives, \d+ missed", page)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_labels_notebook_in_a_real_browser():
    playwright = pytest.importorskip("playwright.sync_api")
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (make setup installs it)")
    port = free_port()
    server = subprocess.Popen(
        [str(MARIMO), "run", str(REPO / "notebooks" / "labels.py"), "--headless", "--host", "127.0.0.1", "--port", str(port), "--no-token"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env(),
    )  # fmt: skip
    try:
        deadline = time.time() + 600
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        args = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=args, headless=True)
            page = browser.new_page(viewport={"width": 1600, "height": 2400})
            # Generous limits, not short ones: a loaded 2-core machine renders slowly
            # (a screenshot of the WebGL viewer has taken over 30 s here).
            page.set_default_timeout(600_000)
            page.goto(f"http://127.0.0.1:{port}", wait_until="domcontentloaded")
            page.get_by_text("Counts per reason").first.wait_for()
            page.get_by_text("centre_outside").first.wait_for()
            # The rerun viewer (600 px high, as the notebook asks) draws into a canvas inside
            # its widget's shadow root; plotly draws SVG, so this canvas is the viewer's.
            find_viewer = """() => { let hit = null;
                const walk = (root) => root.querySelectorAll('*').forEach(e => {
                    if (e.tagName === 'CANVAS' && e.getBoundingClientRect().height >= 500) hit = e;
                    if (e.shadowRoot) walk(e.shadowRoot); });
                walk(document); if (hit) hit.scrollIntoView(); return hit !== null; }"""
            page.wait_for_function(find_viewer)
            time.sleep(15)  # the recording streams in after the cell has run
            page.evaluate(find_viewer)
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "labels_notebook_viewer.png"))
            page.evaluate("() => window.scrollTo(0, 0)")
            page.screenshot(path=str(ARTIFACTS / "labels_notebook.png"), full_page=True)
            browser.close()
        import cv2

        viewer = cv2.imread(str(ARTIFACTS / "labels_notebook_viewer.png"))
        assert (
            viewer is not None and viewer.std() > 10
        )  # the viewer drew something, not a blank area
        assert (ARTIFACTS / "labels_notebook.png").stat().st_size > 10_000
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.mark.slow
def test_labels_notebook_says_why_a_scene_folder_is_bad(tmp_path):
    """A folder that is not a scene shows the reader's error in the notebook, not a blank page."""
    folder = tmp_path / "not_a_scene"
    folder.mkdir()
    source = (REPO / "notebooks" / "labels.py").read_text()
    assert 'mo.ui.text(value=""' in source
    notebook = tmp_path / "labels_bad_folder.py"
    notebook.write_text(
        source.replace('mo.ui.text(value=""', f"mo.ui.text(value={str(folder)!r}", 1)
    )
    out = tmp_path / "out.html"
    subprocess.run(
        [str(MARIMO), "export", "html", str(notebook), "-o", str(out)],
        capture_output=True, text=True, env=env(), timeout=300,
    )  # fmt: skip
    page = out.read_text()
    assert "Cannot read this scene folder" in page
    assert "not_a_scene/scene.json: file not found" in page
