"""Every notebook passes `marimo check`, runs in a real browser without a failing cell and
shows its results, a picture and the rerun viewer, whose layout (views, panels, 3D eye) and
timeline are read back from the viewer itself; bad input shows an error callout.

Cost: about 175 s on one test worker."""

import contextlib
import functools
import http.server
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.py"))
MARIMO = Path(sys.executable).with_name("marimo")
ARTIFACTS = REPO / "test-artifacts"


def env(**extra):
    out = dict(os.environ)
    out.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    out.update(extra)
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


# The views each notebook's viewer must show, as (class, origin): its blueprint's, not the
# grid rerun makes up for a recording without one.
VIEWS = {
    "recipes": {("3D", "/world"), ("2D", "/world/camera/image"), ("TimeSeries", "/counts"), ("TextDocument", "/about")},
    "labels": {("3D", "/world"), ("2D", "/world/camera/image"), ("TimeSeries", "/counts"), ("TextDocument", "/about")},
    "backprojection": {("3D", "/world"), ("2D", "/world/camera/image"), ("TextDocument", "/about")},
    "detection": {("2D", "/camera"), ("TextDocument", "/ap"), ("TextDocument", "/about")},
    "sfm": {("3D", "/world"), ("2D", "/world/camera/image"), ("TextDocument", "/about")},
    "localisation": {("3D", "/world"), ("2D", "/world/camera/image"), ("TimeSeries", "/errors"), ("TextDocument", "/about")},
    "worksite": {("3D", "/world"), ("2D", "/world/camera/image"), ("TimeSeries", "/counts"), ("TextDocument", "/about")},
    "mono3d": {("3D", "/world"), ("2D", "/world/camera/image"), ("TimeSeries", "/counts"), ("TextDocument", "/about")},
}  # fmt: skip
# The viewer's own account (rerun's viewer-control API) as JSON text; null while it starts.
READ_VIEWER = """async (what) => { const viewer = (globalThis.__workbenchViewers ?? [])[0];
    if (!viewer) return null;
    try { return JSON.stringify(what === "state" ? await viewer.get_state() : await viewer.get_blueprint()); }
    catch (error) { return null; } }"""


def view_errors(state: dict) -> list[str]:
    """The errors the viewer's views report, as 'origin: summary'."""
    return [f"{v['origin']}: {r['summary']}" for v in state["views"] for r in v["reports"] if r["severity"] == "error"]  # fmt: skip


def viewer_settled(state: dict | None, name: str) -> bool:
    """Whether the viewer shows the notebook's recording, on its ``frame`` timeline, in the
    expected views, none of them reporting an error (some do while the data streams in)."""
    if not state or not state["recordings"]:
        return False
    recording = state["recordings"][0]
    return (
        "frame" in {t["name"] for t in recording["timelines"]}
        and {(v["class"], v["origin"]) for v in state["views"]} == VIEWS[name]
        and not view_errors(state)
    )


def check_viewer_layout(page, name: str) -> None:
    """The embedded viewer opens with the notebook's blueprint: its views, the side panels
    collapsed, the time cursor on the ``frame`` timeline, every 3D view with its own eye."""
    deadline = time.perf_counter() + 600  # generous: a loaded machine streams slowly
    while True:
        text = page.evaluate(READ_VIEWER, "state")
        state = json.loads(text) if text else None
        if viewer_settled(state, name) or time.perf_counter() > deadline:
            break
        time.sleep(1)
    assert state is not None, f"{name}: the embedded viewer never started"
    shown = {(v["class"], v["origin"]) for v in state["views"]}
    assert shown == VIEWS[name], (
        f"{name}: the viewer shows {sorted(shown)}, not its blueprint's views"
    )
    assert not view_errors(state), f"{name}: {view_errors(state)}"
    assert len(state["recordings"]) == 1, state["recordings"]
    assert state["recordings"][0]["current_time"]["timeline"] == "frame", state["recordings"]
    blueprint = json.loads(page.evaluate(READ_VIEWER, "blueprint"))["blueprint"]
    for panel in ("/blueprint_panel", "/selection_panel"):
        assert blueprint[panel]["PanelBlueprint"]["state"] == "Collapsed", (
            name,
            panel,
            blueprint.get(panel),
        )
    assert blueprint["/time_panel"]["TimePanelBlueprint"]["timeline"] == "frame", blueprint[
        "/time_panel"
    ]
    for view in state["views"]:
        if view["class"] == "3D":
            eye = blueprint.get(f"/view/{view['view_id']}/EyeControls3D", {}).get("EyeControls3D")
            assert eye is not None, f"{name}: the 3D view has no eye of its own (rerun's default)"
            position, target = np.array(eye["position"]), np.array(eye["look_target"])
            assert np.isfinite(position).all() and np.isfinite(target).all(), eye
            assert np.linalg.norm(target - position) > 1e-3, eye


def colourful_fraction(image) -> float:
    """The share of pixels with saturated colour (max - min channel > 40 of 255)."""
    spread = image.max(axis=2).astype(np.int16) - image.min(axis=2).astype(np.int16)
    return float((spread > 40).mean())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# The embedded viewer's JavaScript, as the browser loads it, keeps its WebViewer where the
# test can ask it what it shows (`get_state`, `get_blueprint`: rerun's viewer-control API).
VIEWER_MADE = "this.viewer = new WebViewer();"
VIEWER_KEPT = VIEWER_MADE + " (globalThis.__workbenchViewers ??= []).push(this.viewer);"


@contextlib.contextmanager
def viewer_assets(folder: Path):
    """rerun's notebook widget (its JavaScript with ``VIEWER_KEPT``, and its Wasm) served over
    HTTP on a free local port; the widget's URL, for ``RERUN_NOTEBOOK_ASSET``. Served, the
    67 MB viewer loads in seconds; inlined (the default offline mode) it takes about 45 s on
    2 cores, in every notebook."""
    import rerun_notebook

    static = Path(rerun_notebook.__file__).parent / "static"
    script = (static / "widget.js").read_text()
    assert script.count(VIEWER_MADE) == 1, (
        f"rerun_notebook {rerun_notebook.__version__}: its widget no longer makes its viewer "
        f"with {VIEWER_MADE!r}; update VIEWER_MADE"
    )
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "widget.js").write_text(script.replace(VIEWER_MADE, VIEWER_KEPT))
    shutil.copyfile(static / "re_viewer_bg.wasm", folder / "re_viewer_bg.wasm")

    class Handler(http.server.SimpleHTTPRequestHandler):
        def end_headers(self):
            self.send_header("Access-Control-Allow-Origin", "*")  # the notebook is another origin
            super().end_headers()

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(Handler, directory=str(folder))
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/widget.js"
    finally:
        server.shutdown()
        server.server_close()


@contextlib.contextmanager
def served(notebook: Path, log_path: Path, **extra_env):
    """``marimo run`` on a free port, its output in ``log_path``; the URL."""
    port = free_port()
    with log_path.open("wb") as log:
        server = subprocess.Popen(
            [str(MARIMO), "run", str(notebook), "--headless", "--host", "127.0.0.1", "--port", str(port), "--no-token"],
            stdout=log, stderr=subprocess.STDOUT, env=env(**extra_env),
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


# Where the viewer must show the recording's data in pixels, not only in its state: every
# notebook (the WebGL viewer, a software rasterizer here, paints seconds after its layout
# once its assets are served rather than inlined).
DATA_DRAWN = set(EXPECTED)
# The notebooks whose whole page is kept as a picture: the one reviewers open.
WHOLE_PAGE = {"labels"}


def check_page(page, name: str, start: float) -> None:
    """Wait until a notebook's page shows its results, a picture and the viewer (with its
    data drawn, for ``DATA_DRAWN``); keep the screenshots."""
    import cv2

    for pattern in EXPECTED[name]:
        page.get_by_text(re.compile(pattern)).first.wait_for()
    page.wait_for_function(f"() => ({PICTURES})() >= 1")
    page.wait_for_function(FIND_VIEWER)
    print(f"{name}: cells shown after {time.perf_counter() - start:.0f} s")
    check_viewer_layout(page, name)
    print(f"{name}: viewer layout read back after {time.perf_counter() - start:.0f} s")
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
    if name in WHOLE_PAGE:
        # The whole page, for a person to look at (test-artifacts/); a screenshot of a tall
        # page with the WebGL viewer on it takes seconds on 2 cores.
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
    embedded rerun viewer mounts with its blueprint and timeline (``check_viewer_layout``) and
    draws its data, for ``DATA_DRAWN``, whose screenshots are kept in test-artifacts/."""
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
    with (
        viewer_assets(tmp_path / "viewer") as widget,
        served(notebook, log_path, RERUN_NOTEBOOK_ASSET=widget) as url,
    ):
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
