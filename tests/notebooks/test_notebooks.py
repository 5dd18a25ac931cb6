"""Every notebook passes `marimo check`, runs in a real browser without a failing cell and
shows its results, a picture and the rerun viewer; bad input shows an error callout.

Cost: about 123 s on one test worker."""

import contextlib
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


def test_marimo_check():
    """Every notebook in one ``marimo check`` (its report names the file at fault)."""
    result = subprocess.run(
        [str(MARIMO), "check", "--strict", *map(str, NOTEBOOKS)],
        capture_output=True,
        text=True,
        env=env(),
    )
    assert result.returncode == 0, result.stdout + result.stderr


# What each notebook shows once every cell has run: text of its last computed cells (regexes
# on the rendered page, so the source text cannot match).
EXPECTED = {
    "recipes": [r"The scene in the rerun viewer", r"Frame \d+: colour, depth, instances"],
    "labels": [r"Counts per reason", r"centre_outside", r"Frame \d+: kept labels"],
    "backprojection": [r"How hard this reef is", r"Methods side by side", r"Frame \d+: truth", r"Reprojected mAP per class"],
    "detection": [r"COCO AP above score 0\.10: AP \d\.\d{3}",
                  r"Frame \d+: \d+ true positives, \d+ false positives, \d+ missed"],
    "sfm": [r"These settings: \d+ matches, \d+ inliers, \d+ points kept; rotation error \d+\.\d\d deg",
            r"Matches: RANSAC's inliers"],
    "localisation": [r"Localised \d+ of \d+ frames: (median error \d|no frame localised)", r"Frame \d+: labelled points"],
    "worksite": [r"Model: \d+ objects from \d+ lifted detections", r"Frame \d+: detections in their track"],
    "mono3d": [r"Lifted \d+ of \d+ detections: camera, lidar and fused", r"Frame \d+: 2D boxes, the camera's 3D boxes"],
}  # fmt: skip

FIND_VIEWER = """() => { let hit = null;
    const walk = (root) => root.querySelectorAll('*').forEach(e => {
        if (e.tagName === 'CANVAS' && e.getBoundingClientRect().height >= 500) hit = e;
        if (e.shadowRoot) walk(e.shadowRoot); });
    walk(document); if (hit) hit.scrollIntoView(); return hit !== null; }"""
FIND_VIEWER_BOX = FIND_VIEWER.replace(
    "return hit !== null; }",
    "const r = hit.getBoundingClientRect(); return {x: r.x, y: r.y, width: r.width, height: r.height}; }",
)
# Pictures (mo.image) are <img> elements with decoded pixels.
PICTURES = """() => Array.from(document.querySelectorAll('img')).filter(
    i => i.complete && i.naturalWidth >= 100 && i.naturalHeight >= 100).length"""


def colourful_fraction(image) -> float:
    """The share of pixels with saturated colour (max - min channel > 40 of 255)."""
    import numpy as np

    spread = image.max(axis=2).astype(np.int16) - image.min(axis=2).astype(np.int16)
    return float((spread > 40).mean())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def served(notebook: Path, log_path: Path):
    """``marimo run`` on a free port, its output in ``log_path``; the URL."""
    port = free_port()
    with log_path.open("wb") as log:
        server = subprocess.Popen(
            [str(MARIMO), "run", str(notebook), "--headless", "--host", "127.0.0.1", "--port", str(port), "--no-token"],
            stdout=log, stderr=subprocess.STDOUT, env=env(),
        )  # fmt: skip
        try:
            while True:  # no short deadline: a loaded machine starts slowly
                if server.poll() is not None:
                    raise AssertionError(f"marimo run ended: {log_path.read_text()[-2000:]}")
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=1).close()
                    break
                except OSError:
                    time.sleep(0.5)
            yield f"http://127.0.0.1:{port}"
        finally:
            # A served notebook keeps nothing worth a graceful stop, which marimo takes
            # tens of seconds over (it waits for its sessions).
            server.kill()
            server.wait()


# Where the viewer must show the recording's data, not only mount: the labels notebook (its
# recording is the one reviewers open). On 2 cores the WebGL viewer (a software rasterizer
# here) takes about 40 s from mounting to its first paint, in every notebook; `make test`
# cannot afford that five times, so the other notebooks' viewers must mount at full size
# (the canvas the embedded viewer draws into) and their data is checked by the recording
# tests (tests/viz/test_recordings.py), which read the same log_* output back.
DATA_DRAWN = {"labels"}


def check_page(page, name: str, start: float) -> None:
    """Wait until a notebook's page shows its results, a picture and the viewer (with its
    data drawn, for ``DATA_DRAWN``); keep the screenshots."""
    import cv2

    for pattern in EXPECTED[name]:
        page.get_by_text(re.compile(pattern)).first.wait_for()
    page.wait_for_function(f"() => ({PICTURES})() >= 1")
    page.wait_for_function(FIND_VIEWER)
    print(f"{name}: cells shown after {time.perf_counter() - start:.0f} s")
    if name in DATA_DRAWN:
        viewer_png = ARTIFACTS / f"{name}_notebook_viewer.png"
        # The recording streams in after the cell has run. Until it has, the viewer shows
        # "Loading Rerun..." (pixel spread near 5), then its grey welcome page or an empty
        # view; drawn data (the coloured mesh, the frames) covers a good part of it with
        # saturated colour.
        deadline = time.perf_counter() + 900  # generous: a loaded machine draws slowly
        while True:
            box = page.evaluate(FIND_VIEWER_BOX)
            page.screenshot(path=str(viewer_png), clip=box)
            shot = cv2.imread(str(viewer_png))
            if shot is not None and colourful_fraction(shot) > 0.05:
                break
            assert time.perf_counter() < deadline, (
                f"{name}: the rerun viewer drew nothing: {viewer_png}"
            )
            time.sleep(2)
        print(f"{name}: viewer drawn after {time.perf_counter() - start:.0f} s")
        # A screenshot waits for the viewer's first paint (tens of seconds), so only the
        # notebook that waits for it anyway keeps one of the whole page.
        page.evaluate("() => window.scrollTo(0, 0)")
        page.screenshot(path=str(ARTIFACTS / f"{name}_notebook.png"), full_page=True)
        assert (ARTIFACTS / f"{name}_notebook.png").stat().st_size > 10_000
    box = page.evaluate(FIND_VIEWER_BOX)
    assert box["width"] >= 500 and box["height"] >= 500, box


# The browser tests are split over two files (this one and test_notebooks_browser.py), so
# that the two test workers (pytest-xdist, one file each) share them.
FIRST_HALF = NOTEBOOKS[::2]
SECOND_HALF = NOTEBOOKS[1::2]


@pytest.mark.slow
@pytest.mark.parametrize("notebook", FIRST_HALF, ids=lambda p: p.name)
def test_notebook_in_a_real_browser(notebook, tmp_path):
    """Served by ``marimo run`` and opened in Chromium (``open_in_browser``)."""
    open_in_browser(notebook, tmp_path)


def open_in_browser(notebook: Path, tmp_path: Path) -> None:
    """Served by ``marimo run`` and opened in Chromium: every cell runs without an error (the
    server logs none), the expected results render, at least one picture shows, and the
    embedded rerun viewer mounts (and draws its data, for ``DATA_DRAWN``, whose screenshots
    are kept in test-artifacts/)."""
    playwright = pytest.importorskip("playwright.sync_api")
    chromium = shutil.which("chromium")
    if chromium is None:
        result = subprocess.run([str(MARIMO), "export", "html", str(notebook), "-o", str(tmp_path / "out.html")],
                                capture_output=True, text=True, env=env())  # fmt: skip
        assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
        pytest.skip(
            "ran headless only: Debian's chromium is not installed (make setup installs it)"
        )
    ARTIFACTS.mkdir(exist_ok=True)
    log_path = tmp_path / "server.log"
    with served(notebook, log_path) as url:
        args = ["--no-sandbox", "--disable-gpu-compositing", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=args, headless=True)
            page = browser.new_page(viewport={"width": 1600, "height": 2400})
            # Generous limits, not short ones: a loaded 2-core machine renders slowly
            # (a screenshot of the WebGL viewer has taken over 30 s here).
            page.set_default_timeout(900_000)
            page.goto(url, wait_until="domcontentloaded")
            check_page(page, notebook.stem, time.perf_counter())
            browser.close()
    log = log_path.read_text(errors="replace")
    assert "Traceback" not in log, log[-3000:]


@pytest.mark.slow
@pytest.mark.parametrize("notebook", ["labels", "backprojection"])
def test_a_bad_scene_folder_shows_an_error_callout(notebook, tmp_path):
    """A folder that is not a scene shows the reader's error in the notebook, not a blank page."""
    folder = tmp_path / "not_a_scene"
    folder.mkdir()
    source = (REPO / "notebooks" / f"{notebook}.py").read_text()
    assert 'mo.ui.text(value=""' in source
    bad = tmp_path / f"{notebook}_bad_folder.py"
    bad.write_text(source.replace('mo.ui.text(value=""', f"mo.ui.text(value={str(folder)!r}", 1))
    out = tmp_path / "out.html"
    subprocess.run(
        [str(MARIMO), "export", "html", str(bad), "-o", str(out)],
        capture_output=True, text=True, env=env(), timeout=300,
    )  # fmt: skip
    page = out.read_text()
    assert "Cannot read this scene folder" in page
    assert "not_a_scene/scene.json: file not found" in page
    # The actions that need a result are not offered.
    assert "marimo-button" not in page
