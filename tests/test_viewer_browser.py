"""The viewer page and the API docs in a real browser: headless system Chromium driven by
Playwright, against a real ``subdivnet serve`` on the bundled models.

One server, one browser page for the module; each test one thing. Every request the page makes
is recorded: none may leave the service. The segment test measures the time from choosing a
20k-face file to the coloured frame (printed and written to ``viewer_timing.json`` in the test's
temporary folder: reported, not asserted).

Skipped where Chromium or Playwright is missing, unless ``SUBDIVNET_REQUIRE_BROWSER=1`` (set by
``.ci/run``, which installs both): then their absence fails.
"""

from __future__ import annotations

import colorsys
import io
import json
import os
import shutil
from pathlib import Path
from urllib.parse import urlparse

import httpx
import numpy as np
import pytest
from live_server import ROOT, free_port, kill, start, wait_ready

pytestmark = [pytest.mark.browser, pytest.mark.data]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
DATA = ROOT.parent / "shared" / "data"
BODY = DATA / "human_seg" / "meshes" / "MIT_animation__meshes_bouncing__meshes__mesh_0000.obj"
PSB = DATA / "psb"
GALLERY_SHAPES = ("102", "103", "100")  # two chairs and an ant
CHAIR = "0013"  # a validation chair of splits/coseg_chairs.json
#: where the README's screenshot comes from (copied by hand into docs/ when the page changes)
SCREENSHOT = "viewer.png"


def _need_browser() -> None:
    missing = []
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright package")
    if not Path(CHROMIUM).exists():
        missing.append(f"Chromium at {CHROMIUM}")
    if missing:
        why = f"needs {' and '.join(missing)} (apt-get install chromium; pip install playwright)"
        if os.environ.get("SUBDIVNET_REQUIRE_BROWSER") == "1":
            pytest.fail(why)
        pytest.skip(why)
    if not BODY.is_file() or not (PSB / "meshes").is_dir():
        pytest.skip(f"needs {DATA}")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    _need_browser()
    tmp = tmp_path_factory.mktemp("viewer")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, SUBDIVNET_GALLERY_DIR=str(tmp / "gallery"), SUBDIVNET_WORKERS="2",
               SUBDIVNET_MODELS_DIR=str(ROOT / "models"))
    proc = start(env, port, stderr=None)
    try:
        wait_ready(url, proc, timeout=400)
        with httpx.Client(base_url=url, timeout=120) as c:
            assert c.post("/v1/galleries", json={"name": "psb"}).status_code == 201
            labels = dict(line.split(",") for line in
                          (PSB / "labels.csv").read_text().split()[1:])
            for sid in GALLERY_SHAPES:
                r = c.post("/v1/galleries/psb/shapes", data={
                    "id": sid, "metadata": json.dumps({"class": labels[sid]})},
                    files={"file": (f"{sid}.off", (PSB / "meshes" / f"{sid}.off").read_bytes())})
                assert r.status_code == 201, r.text
        yield url, tmp
    finally:
        kill(proc)


@pytest.fixture(scope="module")
def body_20k(server) -> Path:
    """A human body of 24,000 faces (a 1,500-face human_seg mesh split 1-to-4 twice)."""
    import trimesh

    m = trimesh.load(BODY, process=False)
    v, f = trimesh.remesh.subdivide(*trimesh.remesh.subdivide(m.vertices, m.faces))
    path = server[1] / "body24k.obj"
    trimesh.Trimesh(v, f, process=False).export(path)
    # warm the path once (the timing below is a warm server's)
    with httpx.Client(base_url=server[0], timeout=120) as c:
        r = c.post("/v1/segment", files={"file": ("b.obj", path.read_bytes())})
        assert r.status_code == 200, r.text
    return path


@pytest.fixture(scope="module")
def browser(server):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--headless", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        yield b
        b.close()


@pytest.fixture
def page(browser, server):
    """A fresh page that records console errors and every request outside the service."""
    url = server[0]
    pg = browser.new_page(viewport={"width": 1200, "height": 800})
    pg.errors, pg.outside = [], []
    pg.on("console", lambda m: pg.errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    here = urlparse(url).netloc

    def route(r):
        if urlparse(r.request.url).netloc not in (here, ""):
            pg.outside.append(r.request.url)
            return r.abort()
        return r.continue_()

    pg.route("**/*", route)
    yield pg
    pg.close()


def _open(page, url: str) -> None:
    page.goto(url + "/")
    page.wait_for_selector("body[data-state=idle]")


def _choose(page, path: Path | dict) -> None:
    page.set_input_files("#file", path)
    page.wait_for_selector("body[data-state=done], body[data-state=error]", timeout=120_000)


def _part_colours_seen(png: bytes, legend: list[dict]) -> set[str]:
    """Legend colours that cover at least 0.3% of the 3D view's pixels, matched by hue and
    saturation (shading changes a colour's brightness, not its hue)."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64) / 255.0
    px = img.reshape(-1, 3)
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in px[:: 7]])  # every 7th pixel
    seen = set()
    for e in legend:
        r, g, b = (int(e["color"][i:i + 2], 16) / 255.0 for i in (1, 3, 5))
        h, s, _ = colorsys.rgb_to_hsv(r, g, b)
        if s < 0.3:  # greys: not told apart from the background by hue
            continue
        dh = np.abs(((hsv[:, 0] - h) + 0.5) % 1.0 - 0.5)
        near = (dh < 0.02) & (np.abs(hsv[:, 1] - s) < 0.15) & (hsv[:, 2] > 0.15)
        if near.mean() > 0.003:
            seen.add(e["name"])
    return seen


def test_segment_a_20k_face_upload_is_coloured_by_part(page, server, body_20k):
    url, tmp = server
    _open(page, url)
    _choose(page, body_20k)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    ms = float(page.get_attribute("body", "data-render-ms"))
    (tmp / "viewer_timing.json").write_text(json.dumps({"faces": 24000, "render_ms": ms}))
    print(f"\nviewer: 24,000-face upload -> coloured render in {ms:.0f} ms")  # reported only

    legend = httpx.get(f"{url}/v1/models").json()["models"]
    legend = next(m for m in legend if m["name"] == "human-seg")["legend"]
    assert "human-seg" in page.inner_text("#routing")  # the default segmentation chose it
    rows = page.locator("#legend tr[data-part]")
    assert rows.count() == len(legend) == 8
    assert [rows.nth(i).locator("td").nth(1).inner_text() for i in range(8)] == \
        [e["name"] for e in legend]
    shares = [float(rows.nth(i).locator("td").nth(2).inner_text().rstrip("%")) for i in range(8)]
    assert abs(sum(shares) - 100) < 0.5

    png = page.locator("#view").screenshot()
    (tmp / SCREENSHOT).write_bytes(page.screenshot())
    seen = _part_colours_seen(png, legend)
    assert len(seen) >= 4, seen

    box = page.locator("#view").bounding_box()  # the fitted mesh covers the view's centre
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.wait_for_selector("#tip:not([hidden])", timeout=5000)
    assert page.inner_text("#tip").split(" (face")[0] in {e["name"] for e in legend}
    assert not page.errors and not page.outside


def test_a_chair_shows_its_parts_by_name(page, server):
    """Without ?model=, a chair goes to the COSEG chair model: its legend names the back, seat
    and legs in their colours, which the drawing shows, and the page says why that model."""
    url, _ = server
    chair = DATA / "coseg" / "chairs" / "meshes" / f"{CHAIR}.obj"
    _open(page, url)
    _choose(page, chair)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert "coseg-chairs" in page.inner_text("#routing")
    legend = next(m for m in httpx.get(f"{url}/v1/models").json()["models"]
                  if m["name"] == "coseg-chairs")["legend"]
    rows = page.locator("#legend tr[data-part]")
    assert [rows.nth(i).locator("td").nth(1).inner_text() for i in range(rows.count())] == \
        [e["name"] for e in legend] == ["back", "seat", "legs"]
    seen = _part_colours_seen(page.locator("#view").screenshot(), legend)
    assert len(seen) >= 2, seen
    assert not page.errors and not page.outside


def test_a_shape_no_part_model_knows_is_said_plainly(page, server):
    """A plain sphere is no kind of shape any part model knows: the page says so, with how far
    it is from each, instead of painting parts on it."""
    import trimesh

    url, tmp = server
    path = tmp / "ball.obj"
    trimesh.creation.icosphere(4).export(path)
    _open(page, url)
    _choose(page, path)
    assert page.get_attribute("body", "data-state") == "error"
    text = page.inner_text("#error")
    assert "no-part-model" in text and "human-seg" in text and "coseg-chairs" in text
    assert not page.outside


def test_classify_shows_the_top_classes(page, server):
    url, _ = server
    _open(page, url)
    page.click("button[data-task=classify]")
    _choose(page, PSB / "meshes" / "103.off")
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert page.inner_text("#label").strip()
    assert page.locator("#scores tr").count() == 5
    assert not page.errors and not page.outside


def test_similar_shapes_with_previews(page, server):
    url, _ = server
    _open(page, url)
    page.click("button[data-task=search]")
    assert page.locator("#gallery option").first.get_attribute("value") == "psb"
    _choose(page, PSB / "meshes" / "107.off")  # a chair not in the gallery
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    hits = page.locator("#hits li")
    assert hits.count() == len(GALLERY_SHAPES)
    assert "Chair" in hits.first.inner_text()
    # the gallery's model (the default, shapedb-posterior) is calibrated: every hit shows how
    # likely it is of the upload's class, and the heading whether the upload is like the
    # model's training shapes
    assert hits.locator(".badge.match").count() == len(GALLERY_SHAPES)
    assert hits.first.locator(".badge.match").inner_text().startswith("match ")
    assert page.locator("#result h2 .badge").count() == 1
    page.wait_for_function("document.querySelectorAll('#hits img').length === 3", timeout=10_000)
    assert not page.errors and not page.outside


def test_a_problem_is_shown_as_a_readable_message(page, server):
    url, _ = server
    _open(page, url)
    _choose(page, {"name": "notes.txt", "mimeType": "text/plain", "buffer": b"hello"})
    assert page.get_attribute("body", "data-state") == "error"
    text = page.inner_text("#error")
    assert "415" in text and "unsupported-format" in text and "txt" in text
    assert not page.outside


@pytest.mark.parametrize("path, ready", [
    ("/docs", ".swagger-ui .info .title"),
    ("/redoc", "h1"),
])
def test_api_docs_load_offline(page, server, path, ready):
    url, _ = server
    page.goto(url + path)
    page.wait_for_selector(ready, timeout=30_000)
    assert "SubdivNet" in page.inner_text(ready)
    assert not page.outside, page.outside
    assert not page.errors


def test_a_dropped_stl_is_shown(page, server):
    """Drag and drop (here: a binary STL): the mesh is drawn and answered like an opened file."""
    import trimesh

    url, _ = server
    _open(page, url)
    page.click("button[data-task=classify]")
    stl = list(trimesh.creation.capsule(height=1.0, radius=0.4).export(file_type="stl"))
    page.evaluate("""(bytes) => {
        const dt = new DataTransfer();
        dt.items.add(new File([new Uint8Array(bytes)], "capsule.stl"));
        document.getElementById("stage").dispatchEvent(
            new DragEvent("drop", {dataTransfer: dt, bubbles: true, cancelable: true}));
    }""", stl)
    page.wait_for_selector("body[data-state=done], body[data-state=error]", timeout=120_000)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert page.evaluate("window.viewerState.mesh.geometry.attributes.position.count") == \
        3 * len(trimesh.creation.capsule(height=1.0, radius=0.4).faces)
    assert page.locator("#scores tr").count() == 5
    assert not page.errors and not page.outside
