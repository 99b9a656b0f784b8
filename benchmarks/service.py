"""Load benchmark of the HTTP service on loopback, and gallery search at 100k shapes.

Starts ``subdivnet serve`` (a real uvicorn process, 127.0.0.1 only) on the bundled models in
``models/`` (or ``--models DIR``; with none, tiny test models are built), then for each endpoint
(classify, segment, embed) and 1, 2 and 4 concurrent clients sends the same ~20k-face upload,
bounded by ``--requests`` per setting and ``--max-seconds``. Prints p50 / p95 / p99 latency,
throughput and the status codes (any 5xx is flagged). Then fills a gallery with ``--gallery``
random unit vectors (100k) and times top-10 search: the store alone, and ``POST
/v1/galleries/{g}/search?id=`` end to end through the server.

    python benchmarks/service.py                       # psb mesh of ~20k faces if data is present
    python benchmarks/service.py --requests 10 --clients 1 2
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# this file is called service.py: keep its folder off sys.path so `import service` is the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def _mesh(path: str | None) -> tuple[str, bytes, int]:
    """(file name, bytes, faces) of the upload: given, a ~20k-face psb mesh, or an icosphere."""
    from remesh.io import load

    if path:
        p = Path(path)
    else:
        p = DATA / "psb" / "meshes" / "109.off"
    if p.is_file():
        data = p.read_bytes()
        return p.name, data, len(load(data, p.suffix.lstrip("."))[1])
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5)  # 20480 faces
    m.vertices += np.random.default_rng(0).normal(scale=0.01, size=m.vertices.shape)
    data = m.export(file_type="ply")
    return "icosphere5.ply", data, len(m.faces)


def _untrained_models(root: Path, base: int = 96, depth: int = 3) -> Path:
    """Real architectures (VGG classifier, U-Net, VGG embedder) with random weights, exported
    by ``model_export`` (torch in this benchmark process only; the server never imports it):
    realistic inference cost before trained models are bundled."""
    import torch

    from model_export.export import export_onnx, tensor_specs
    from model_export.networks import build_network
    from remesh.features import FEATURE_VERSION
    from remesh.manifest import Manifest, sha256_file

    torch.manual_seed(0)
    nets = {
        "vgg_classify": (build_network("vgg", n_classes=18, depth=depth),
                         [f"class{i}" for i in range(18)], []),
        "unet_segment": (build_network("unet", n_classes=8, depth=depth),
                         [f"part{i}" for i in range(1, 9)], list(range(1, 9))),
        "vgg_embed": (build_network("vgg-embed", embedding_dim=128, depth=depth), [], []),
    }
    for name, (net, labels, ids) in nets.items():
        net.eval()
        d = root / name
        onnx_path = export_onnx(net, d / "model.onnx")
        n_out = 128 if net.task == "embed" else len(labels)
        ins, outs = tensor_specs(net, n_out)
        Manifest(name=name, task=net.task, labels=labels, feature_version=FEATURE_VERSION,
                 depth=depth, base_faces=base, base_faces_min=4, base_faces_max=int(2.5 * base),
                 inputs=ins, outputs=outs, opset=20, sha256=sha256_file(onnx_path),
                 label_ids=ids, architecture=net.architecture,
                 embedding_dim=128 if net.task == "embed" else 0,
                 metrics={"note": "untrained, for timing"}).save(d / "manifest.json")
    return root


def _models_dir(arg: str | None, tmp: Path, untrained: bool = False) -> Path:
    if arg:
        return Path(arg)
    if untrained:
        print("# models: real architectures, random weights (benchmark only)")
        return _untrained_models(tmp / "models")
    bundled = ROOT / "models"
    if any(bundled.glob("*/manifest.json")):
        return bundled
    sys.path.insert(0, str(ROOT / "tests"))
    from service_fixtures import build_models_dir

    print("# no bundled models: tiny test models (base 96, depth 3; no real network cost)")
    return build_models_dir(tmp / "models", base_faces=96, depth=3)


def _serve(env: dict, port: int) -> subprocess.Popen:
    """``subdivnet serve`` on ``port``, returned once ``/readyz`` answers 200."""
    sys.path.insert(0, str(ROOT / "tests"))
    from live_server import wait_ready

    proc = subprocess.Popen(
        [sys.executable, "-m", "subdivnet.cli", "serve", "--host", "127.0.0.1", "--port",
         str(port), "--log-level", "warning"],
        env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        wait_ready(f"http://127.0.0.1:{port}", proc, timeout=300)
    except AssertionError as e:
        raise SystemExit(f"server did not start: {e}") from None
    return proc


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _load_run(url: str, path: str, files: dict, clients: int, n: int, max_s: float) -> dict:
    lat: list[float] = []
    codes: Counter = Counter()
    lock = threading.Lock()
    budget = {"left": n}
    deadline = time.monotonic() + max_s

    def client() -> None:
        with httpx.Client(timeout=120) as c:
            while time.monotonic() < deadline:
                with lock:
                    if budget["left"] <= 0:
                        return
                    budget["left"] -= 1
                t0 = time.perf_counter()
                try:
                    status = c.post(url + path, files=files).status_code
                except httpx.HTTPError:
                    status = -1
                with lock:
                    codes[status] += 1
                    if status == 200:
                        lat.append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    threads = [threading.Thread(target=client) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return {"lat": lat, "codes": dict(codes), "wall": wall,
            "rps": sum(codes.values()) / wall if wall else 0.0}


def _fill_gallery(gallery_dir: Path, name: str, dim: int, model: str, n: int) -> None:
    from service.gallery import SQLiteGalleryStore

    store = SQLiteGalleryStore(gallery_dir / "gallery.sqlite3")
    store.create_gallery(name, dim, model)
    rng = np.random.default_rng(0)
    classes = [f"c{i}" for i in range(20)]
    for start in range(0, n, 10_000):
        vecs = rng.normal(size=(min(10_000, n - start), dim)).astype(np.float32)
        store.add_many(name, [(f"s{start + i}", v, {"class": classes[(start + i) % 20]})
                              for i, v in enumerate(vecs)])
    store.close()


def _search_alone(gallery_dir: Path, name: str, dim: int, queries: int) -> dict[str, list[float]]:
    from service.gallery import SQLiteGalleryStore

    t0 = time.perf_counter()
    store = SQLiteGalleryStore(gallery_dir / "gallery.sqlite3")
    rebuild = time.perf_counter() - t0
    rng = np.random.default_rng(1)
    out: dict[str, list[float]] = {"top-10": [], "top-10 + filter (1/20)": []}
    for i in range(queries):
        q = rng.normal(size=dim)
        t0 = time.perf_counter()
        store.search(name, q, 10)
        out["top-10"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        store.search(name, q, 10, {"class": f"c{i % 20}"})
        out["top-10 + filter (1/20)"].append(time.perf_counter() - t0)
    store.close()
    print(f"# {name}: in-memory index rebuilt from SQLite in {rebuild:.2f} s")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=None, help="upload file (default: psb 109.off, ~20k faces)")
    ap.add_argument("--models", default=None)
    ap.add_argument("--untrained", action="store_true",
                    help="export untrained real architectures (needs torch) instead of models/")
    ap.add_argument("--clients", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--endpoints", nargs="*", default=["classify", "segment", "embed"])
    ap.add_argument("--requests", type=int, default=24, help="per endpoint and client count")
    ap.add_argument("--max-seconds", type=float, default=90.0, help="per endpoint and clients")
    ap.add_argument("--gallery", type=int, default=100_000, help="shapes in the search gallery")
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--search-dims", type=int, nargs="*", default=[128, 256],
                    help="extra embedding sizes timed for search alone (beside the model's)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="svcbench"))
    models = _models_dir(args.models, tmp, args.untrained)
    name, data, n_faces = _mesh(args.mesh)
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}; workers={args.workers}; models={models}; "
          f"load average {os.getloadavg()[0]:.1f} (shared machine: other jobs inflate latency)")
    print(f"# upload: {name}, {len(data) / 1e6:.2f} MB, {n_faces} faces")

    from service.registry import ModelRegistry

    reg = ModelRegistry.load(models)
    emb = reg.resolve("embed")
    dim = emb.manifest.embedding_dim or int(emb.manifest.outputs[-1].shape[-1])
    gallery_dir = tmp / "gallery"
    t0 = time.perf_counter()
    _fill_gallery(gallery_dir, "bench", dim, emb.name, args.gallery)
    print(f"# gallery: {args.gallery} x {dim} filled in {time.perf_counter() - t0:.1f} s")
    extra = [d for d in args.search_dims if d != dim]
    for d in extra:
        _fill_gallery(gallery_dir, f"bench{d}", d, emb.name, args.gallery)

    env = dict(os.environ, SUBDIVNET_MODELS_DIR=str(models), SUBDIVNET_GALLERY_DIR=str(gallery_dir),
               SUBDIVNET_WORKERS=str(args.workers), SUBDIVNET_MAX_QUEUE="16")
    sys.path.insert(0, str(ROOT / "tests"))
    from live_server import free_port

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = _serve(env, port)
    fives = 0
    try:
        files = {"file": (name, data, "application/octet-stream")}
        httpx.post(f"{url}/v1/classify", files=files, timeout=120)  # first-request effects
        print("\n| endpoint | clients | n | p50 s | p95 s | p99 s | req/s | statuses |")
        print("|---|---|---|---|---|---|---|---|")
        for ep in args.endpoints:
            for c in args.clients:
                r = _load_run(url, f"/v1/{ep}", files, c, args.requests, args.max_seconds)
                lat = r["lat"]
                fives += sum(v for k, v in r["codes"].items() if k >= 500 or k < 0)
                print(f"| {ep} | {c} | {len(lat)} | {_pct(lat, 50):.3f} | {_pct(lat, 95):.3f} | "
                      f"{_pct(lat, 99):.3f} | {r['rps']:.2f} | {r['codes']} |", flush=True)
        http_lat = []
        with httpx.Client(timeout=30) as c:
            for i in range(args.queries):
                t0 = time.perf_counter()
                resp = c.post(f"{url}/v1/galleries/bench/search", params={"id": f"s{i}", "k": 10})
                http_lat.append(time.perf_counter() - t0)
                fives += resp.status_code >= 500
    finally:
        _stop(proc)

    rows = []
    for name, d in [("bench", dim)] + [(f"bench{d}", d) for d in extra]:
        for label, xs in _search_alone(gallery_dir, name, d, args.queries).items():
            rows.append((f"{label}, dim {d}, store alone", xs))
    rows.append((f"HTTP search by id, dim {dim}, end to end", http_lat))
    print(f"\n| search top-10, {args.gallery} shapes | n | p50 ms | p95 ms | p99 ms |")
    print("|---|---|---|---|---|")
    for label, xs in rows:
        print(f"| {label} | {len(xs)} | {1e3 * _pct(xs, 50):.2f} | {1e3 * _pct(xs, 95):.2f} | "
              f"{1e3 * _pct(xs, 99):.2f} |")
    print(f"\n5xx or failed requests: {fives}; load average at the end "
          f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
