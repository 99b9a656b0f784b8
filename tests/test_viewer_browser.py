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
#: a second gallery: more shapes (k below its size), long ids and metadata (cards that must fit)
MORE = "psb-more"
MORE_SHAPES = {
    "102": "chair_102_from_the_2024_furniture_catalogue_scan_batch_7.off",
    "103": "chair-103",
    "100": "ant_100_" + "_".join(["segment"] * 25),  # longer than three lines: its tooltip tells
    "105": "chair_105_with_a_rather_long_name",
    "21": "cup_21",
}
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
            assert c.post("/v1/galleries", json={"name": MORE}).status_code == 201
            for sid, long_id in MORE_SHAPES.items():
                meta = {"class": labels[sid], "source": "a-scan-of-the-catalogue-" * 3}
                r = c.post(f"/v1/galleries/{MORE}/shapes", data={
                    "id": long_id, "metadata": json.dumps(meta)},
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


def test_an_out_of_distribution_answer_is_said_plainly(page, server):
    """#31: an answer flagged out of distribution shows no confident percentage; the page says
    plainly that the model does not know this kind of shape (a sphere to the classifier, the
    cartoon Homer to the body-part model chosen by hand), and draws the scores as a guess."""
    import trimesh

    url, tmp = server
    ball = tmp / "ood_ball.obj"
    trimesh.creation.icosphere(4).export(ball)
    _open(page, url)
    page.click("button[data-task=classify]")
    _choose(page, ball)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    head = page.inner_text("#label")
    assert "Not a kind of shape this model knows" in head and "out of distribution" in head
    assert "confidence" not in page.inner_text("#result")
    assert "nearest class is" in page.inner_text(".ood-note")
    assert page.locator("#scores.guess").count() == 1

    homer = DATA / "test_meshes" / "homer.obj"
    if not homer.is_file():
        pytest.skip(f"needs {homer}")
    _open(page, url)  # a fresh page: nothing on screen to ask again about
    page.select_option("#model", "human-seg")
    _choose(page, homer)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    result = page.inner_text("#result")
    assert "out of distribution" in result and "confidence" not in result
    assert "read these parts as a guess" in page.inner_text(".ood-note")
    assert not page.errors and not page.outside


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


def _settle(page) -> None:
    """Wait for the run a changed setting started (it began synchronously in the change)."""
    page.wait_for_selector("body[data-state=done], body[data-state=error]", timeout=120_000)


def _commit(page, selector: str, value: str) -> None:
    """Type a value into a number input and leave it (its change event)."""
    page.fill(selector, value)
    page.locator(selector).blur()


@pytest.mark.parametrize("width, height", [(1400, 900), (1920, 1080)])
def test_hit_cards_fit_the_side_panel(page, server, width, height):
    """#32: each similar-shape card (preview, id, score, match probability, metadata) lies inside
    the side panel; its score and match are shown whole, an id or metadata too long to show
    whole has its full text as its tooltip."""
    url, _ = server
    page.set_viewport_size({"width": width, "height": height})
    _open(page, url)
    page.click("button[data-task=search]")
    page.select_option("#gallery", MORE)
    _choose(page, PSB / "meshes" / "107.off")
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    hits = page.locator("#hits li")
    assert hits.count() == len(MORE_SHAPES)
    assert page.evaluate("(a => a.scrollWidth <= a.clientWidth)(document.querySelector('aside'))")
    panel = page.locator("aside").bounding_box()

    def inside(box, outer):
        return (outer["x"] - 0.5 <= box["x"] and box["x"] + box["width"] <= outer["x"] +
                outer["width"] + 0.5 and outer["y"] - 0.5 <= box["y"] and
                box["y"] + box["height"] <= outer["y"] + outer["height"] + 0.5)

    clipped = "e => e.scrollWidth > e.clientWidth || e.scrollHeight > e.clientHeight"
    for i in range(hits.count()):
        card = hits.nth(i)
        card.scroll_into_view_if_needed()
        box = card.bounding_box()
        assert inside(box, page.locator("aside").bounding_box()), (i, box, panel)
        sid = card.get_attribute("data-id")
        assert sid in MORE_SHAPES.values()
        assert card.locator(".hit-id").get_attribute("title") == sid
        for sel in (".hit-id", ".score", ".badge.match", ".meta", "img, .noprev"):
            el = card.locator(sel)
            assert inside(el.bounding_box(), box), (sid, sel)
            if sel in (".score", ".badge.match"):
                assert not el.evaluate(clipped), (sid, sel)
            elif sel != "img, .noprev" and el.evaluate(clipped):
                assert el.get_attribute("title") == el.text_content(), (sid, sel)
    assert not page.errors and not page.outside


def test_a_new_gallery_or_votes_asks_again(page, server):
    """#32: changing the gallery (search) or the votes (classify) asks again about the mesh on
    screen, without opening it again, and shows the new answer."""
    url, _ = server
    _open(page, url)
    page.click("button[data-task=search]")
    _choose(page, PSB / "meshes" / "107.off")
    assert page.locator("#hits li").count() == len(GALLERY_SHAPES)
    meshes = []
    page.on("request", lambda r: meshes.append(r.url) if "/v1/mesh" in r.url else None)

    with page.expect_request(lambda r: f"/v1/galleries/{MORE}/search" in r.url, timeout=10_000):
        page.select_option("#gallery", MORE)
    _settle(page)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert MORE in page.inner_text("#result h2")
    assert page.locator("#hits li").count() == len(MORE_SHAPES)

    page.click("button[data-task=classify]")
    _settle(page)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    bases = page.text_content("#report p")
    with page.expect_request(lambda r: "/v1/classify" in r.url and "votes=2" in r.url,
                             timeout=10_000):
        _commit(page, "#votes", "2")
    _settle(page)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert page.locator("#scores tr").count() == 5
    # two remeshings voted: the report names a base size for each
    one = bases.split("; base ")[1].split(" faces")[0]
    two = page.text_content("#report p").split("; base ")[1].split(" faces")[0]
    assert len(one.split(", ")) == 1 and len(two.split(", ")) == 2, (one, two)
    assert not meshes  # the mesh on screen was not fetched again
    assert not page.errors and not page.outside


def _busy_share(png: bytes) -> float:
    """The share of the 3D view's pixels that are not its background (#f3f4f6)."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    return float((np.abs(img - [243, 244, 246]).max(axis=2) > 24).mean())


def test_a_failed_upload_clears_the_old_mesh(page, server):
    """#32: after an upload the service refuses, the view no longer shows the previous mesh, nor
    its answer: the error message is all there is."""
    url, _ = server
    _open(page, url)
    page.click("button[data-task=classify]")
    _choose(page, PSB / "meshes" / "103.off")
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    faces = page.evaluate("window.viewerState.mesh.geometry.attributes.position.count / 3")
    drawn = page.get_attribute("#view", "data-faces")  # what the page says it draws
    assert faces > 1000 and _busy_share(page.locator("#view").screenshot()) > 0.05

    _choose(page, {"name": "broken.obj", "mimeType": "text/plain",
                   "buffer": b"this is not a mesh\nv 1 2\nf 1 2 9\n"})
    assert page.get_attribute("body", "data-state") == "error"
    text = page.inner_text("#error")
    assert page.is_visible("#error") and "400" in text and "unparsable-mesh" in text
    assert _busy_share(page.locator("#view").screenshot()) < 0.02  # the "drop a mesh" hint
    assert page.is_visible("#drop") and page.evaluate("window.viewerState.mesh") is None
    assert page.inner_text("#result").strip() == "" and page.is_hidden("#report-box")
    assert (drawn, page.get_attribute("#view", "data-faces")) == (str(faces), "0")
    assert not page.outside


def test_a_model_picker_per_task(page, server):
    """#32: each task's picker lists the served models of the task from GET /v1/models, the
    default first (segment: "automatic (routed)"); a chosen model is sent as ?model= (the
    default is not) and named in the answer; a change asks again about the mesh on screen."""
    url, _ = server
    info = httpx.get(f"{url}/v1/models").json()
    served = {t: {m["name"] for m in info["models"] if m["task"] == t}
              for t in ("segment", "classify")}
    assert info["defaults"]["segment"] == "route"
    _open(page, url)
    opts = page.locator("#model option")
    assert opts.first.inner_text() == "automatic (routed)"
    assert opts.first.get_attribute("value") == ""
    assert {opts.nth(i).get_attribute("value") for i in range(1, opts.count())} == served["segment"]

    page.click("button[data-task=classify]")
    default = info["defaults"]["classify"]
    assert opts.first.inner_text() == f"{default} (default)"
    assert opts.first.get_attribute("value") == ""
    assert {opts.nth(i).get_attribute("value") for i in range(1, opts.count())} == \
        served["classify"] - {default}
    with page.expect_request(lambda r: "/v1/classify" in r.url) as first:
        page.set_input_files("#file", str(PSB / "meshes" / "103.off"))
    _settle(page)
    assert "model=" not in first.value.url
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert default in page.inner_text("#result")
    other = sorted(served["classify"] - {default})[0]
    with page.expect_request(lambda r: "/v1/classify" in r.url and f"model={other}" in r.url,
                             timeout=10_000):
        page.select_option("#model", other)
    _settle(page)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert f"model {other}" in page.inner_text("#result")
    assert other in page.inner_text("#status")

    page.click("button[data-task=segment]")  # the chair: routed to coseg-chairs
    _settle(page)
    assert page.input_value("#model") == ""
    assert "coseg-chairs" in page.inner_text("#routing")
    with page.expect_request(lambda r: "/v1/segment" in r.url and "model=coseg-chairs" in r.url,
                             timeout=10_000):
        page.select_option("#model", "coseg-chairs")
    _settle(page)
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert page.locator("#routing").count() == 0  # chosen, not routed
    assert "model coseg-chairs" in page.inner_text("#result")
    page.click("button[data-task=classify]")
    assert page.input_value("#model") == other  # each task keeps its own choice
    _settle(page)
    assert not page.errors and not page.outside


def test_k_sets_how_many_similar_shapes(page, server):
    """#32: the number of similar shapes is the k control's (default 8), sent as k=; over the
    server's limit (SUBDIVNET_MAX_TOP_K, 100 here) its readable 422 is shown."""
    url, _ = server
    _open(page, url)
    page.click("button[data-task=search]")
    assert page.input_value("#k") == "8"
    page.select_option("#gallery", MORE)
    _commit(page, "#k", "3")
    with page.expect_request(lambda r: f"/v1/galleries/{MORE}/search" in r.url) as req:
        page.set_input_files("#file", str(PSB / "meshes" / "107.off"))
    _settle(page)
    assert "k=3" in req.value.url.split("?")[1].split("&")
    assert page.get_attribute("body", "data-state") == "done", page.inner_text("#error")
    assert page.locator("#hits li").count() == 3 < len(MORE_SHAPES)

    with page.expect_response(lambda r: "k=101" in r.url, timeout=10_000) as res:
        _commit(page, "#k", "101")
    assert res.value.status == 422
    _settle(page)
    assert page.get_attribute("body", "data-state") == "error"
    text = page.inner_text("#error")
    assert "422" in text and "bad-parameter" in text and "k must be in [0, 100], got 101" in text
    assert page.locator("#hits li").count() == 0
    assert not page.outside
