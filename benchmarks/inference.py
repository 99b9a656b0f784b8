"""Forward latency (median, batch 1) of each network: torch eager vs onnxruntime, and peak memory.

    python -m benchmarks.inference [--repeats 20] [--sizes 3072 12288 16384] [--nets vgg ...]

Meshes are synthetic spheres in block order (``model_export.synthetic``) with the exact face
counts: classifier / embedder at depth 4 (base 12, 48, 64), segmenters at depth 3 (base 48,
192, 256). Networks use their default (full-size) widths and random weights, BatchNorm folded
for ONNX. onnxruntime: one intra-op thread, ``allow_spinning=0`` (DESIGN.md). torch eager is
timed with 1 thread (same resources as one onnxruntime worker) and with the default threads.
Each (network, size) is measured in fresh processes: timing (warm-up, then calls of the three
backends interleaved so machine load affects them alike) and, separately per backend, peak
memory = rise of the process high-water mark (VmHWM) over the RSS just before the first forward
(model and inputs loaded, onnxruntime session created), in MiB.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from model_export.export import export_onnx, make_session, run_onnx
from model_export.networks import DeepLabV3Plus, Embedder, UNet, VGGClassifier
from model_export.synthetic import synthetic_inputs

NETS = {
    "vgg": lambda: VGGClassifier(18, depth=4),
    "unet": lambda: UNet(8, depth=3),
    "deeplabv3plus": lambda: DeepLabV3Plus(8, depth=3),
    "embed": lambda: Embedder(128, depth=4),
}


def _rss_mib(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _reset_peak() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def _peak(fn) -> float:
    """Rise of the high-water mark over the RSS before one cold call of ``fn``, MiB."""
    _reset_peak()
    before = _rss_mib("VmRSS")
    fn()
    return max(_rss_mib("VmHWM") - before, 0.0)


def _interleaved(fns: dict[str, object], repeats: int) -> dict[str, float]:
    """Median ms of each function, calls interleaved so machine load hits all alike."""
    for fn in fns.values():
        fn()  # warm-up
    ts: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            ts[k].append((time.perf_counter() - t0) * 1e3)
    return {k: statistics.median(v) for k, v in ts.items()}


def _child(name: str, n_faces: int, onnx_path: str, state: str, mode: str, repeats: int) -> dict:
    """One measurement in a fresh process: ``mode`` = ``mem-torch`` | ``mem-ort`` | ``time``."""
    net = NETS[name]().eval()
    net.load_state_dict(torch.load(state, weights_only=True))
    base = n_faces // 4**net.depth
    ex = synthetic_inputs([base], net.depth, net.input_names, seed=0)
    args = [torch.from_numpy(ex[n]) for n in net.input_names]

    def fwd_torch() -> None:
        with torch.inference_mode():
            net(*args)

    torch.set_num_threads(1)
    if mode == "mem-torch":
        return {"torch1_mib": _peak(fwd_torch)}
    sess = make_session(onnx_path, threads=1)
    if mode == "mem-ort":
        return {"ort_mib": _peak(lambda: run_onnx(sess, ex))}

    def fwd_torch1() -> None:
        torch.set_num_threads(1)
        fwd_torch()

    def fwd_torchn() -> None:
        torch.set_num_threads(os.cpu_count() or 1)
        fwd_torch()

    def fwd_ort() -> None:
        run_onnx(sess, ex)

    row: dict = {"net": name, "faces": n_faces, "base": base, "depth": net.depth}
    t = _interleaved({"torch1": fwd_torch1, "torchN": fwd_torchn, "ort": fwd_ort}, repeats)
    row.update({f"{k}_ms": v for k, v in t.items()})
    torch.set_num_threads(1)
    with torch.inference_mode():
        ref = net(*args).numpy()
    row["max_diff"] = float(np.abs(run_onnx(sess, ex) - ref).max())
    return row


def _spawn(*argv: str) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.inference", "--child", *argv]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench(name: str, sizes: list[int], repeats: int, tmp: Path) -> list[dict]:
    """Export once, then measure each size in fresh processes (memory) and one timing process."""
    torch.manual_seed(0)
    net = NETS[name]().eval()
    onnx_path = export_onnx(net, tmp / name / "model.onnx")
    state = tmp / name / "state.pt"
    torch.save(net.state_dict(), state)
    rows = []
    for n_faces in sizes:
        common = (name, str(n_faces), str(onnx_path), str(state))
        row = _spawn(*common, "time", str(repeats))
        row.update(_spawn(*common, "mem-torch", "0"))
        row.update(_spawn(*common, "mem-ort", "0"))
        rows.append(row)
        print(_fmt(row), flush=True)
    return rows


HEADER = (
    f"{'net':<14}{'faces':>7}{'base':>6}{'D':>3}{'torch1 ms':>11}{'torchN ms':>11}"
    f"{'ort ms':>9}{'speedup':>9}{'torch MiB':>11}{'ort MiB':>9}{'maxdiff':>10}"
)


def _fmt(r: dict) -> str:
    return (
        f"{r['net']:<14}{r['faces']:>7}{r['base']:>6}{r['depth']:>3}{r['torch1_ms']:>11.1f}"
        f"{r['torchN_ms']:>11.1f}{r['ort_ms']:>9.1f}{r['torch1_ms'] / r['ort_ms']:>8.2f}x"
        f"{r['torch1_mib']:>11.1f}{r['ort_mib']:>9.1f}{r['max_diff']:>10.1e}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--sizes", type=int, nargs="+", default=[3072, 12288, 16384])
    ap.add_argument("--nets", nargs="+", default=list(NETS), choices=list(NETS))
    ap.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        name, faces, onnx_path, state, mode, repeats = args.child
        print(json.dumps(_child(name, int(faces), onnx_path, state, mode, int(repeats))))
        return
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, onnxruntime {__import__('onnxruntime').__version__}; "
        f"median of {args.repeats}, batch 1; speedup = torch(1 thread) / ort(1 thread)"
    )
    print(HEADER, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.nets:
            bench(name, args.sizes, args.repeats, Path(tmp))


if __name__ == "__main__":
    main()
