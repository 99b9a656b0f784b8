"""Training step time (forward + backward + AdamW step): padded against packed batches.

    python -m benchmarks.train_step DATA_DIR [--batch-size 16] [--batches 12] [--repeats 3]
        [--arch vgg-embed] [--threads 2]

``DATA_DIR`` is a folder of remeshed ``<stem>_s<seed>.npz`` (``subdivnet remesh``), e.g.
``data_cache/psb_b96_d3_v3``. The same seeded random batches run in both layouts
(``model_export.data.collate(..., packed=...)``; the outputs and gradients are the same,
``tests/test_train.py``), interleaved so machine load affects both alike. For each layout: the
median seconds per step over ``repeats`` passes of the batches, and the faces the network runs
on per step (padded: batch x largest base x 4**D; packed: the batch's real faces).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from model_export.data import MeshDataset, Sample, collate, list_remeshed
from model_export.networks import build_network


def _step(net, opt, items, task: str, packed: bool) -> float:
    t0 = time.perf_counter()
    args, _, _ = collate(items, net.input_names, task, packed=packed)
    out = net(*args)
    loss = out.square().mean()  # the layouts' cost, not a training objective
    opt.zero_grad()
    loss.backward()
    opt.step()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--batches", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--arch", default="vgg-embed", choices=["vgg", "vgg-embed"])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    files = list_remeshed(args.data)
    samples = [Sample(stem, seed, p, 0) for stem, rows in sorted(files.items())
               for seed, p in rows]
    ds = MeshDataset(samples, "classify")
    rng = np.random.default_rng(0)
    batches = [[ds[int(i)] for i in rng.choice(len(ds), args.batch_size, replace=False)]
               for _ in range(args.batches)]
    depth = batches[0][0]["h"].depth
    torch.manual_seed(0)
    kw = {"embedding_dim": 128} if args.arch == "vgg-embed" else {"n_classes": 18}
    net = build_network(args.arch, depth=depth, **kw)
    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    times: dict[bool, list[float]] = {False: [], True: []}
    for packed in (False, True):  # warm-up
        _step(net, opt, batches[0], "classify", packed)
    for _ in range(args.repeats):
        for items in batches:
            for packed in (False, True):
                times[packed].append(_step(net, opt, items, "classify", packed))
    bases = [[it["h"].base_faces for it in items] for items in batches]
    faces = {False: [len(b) * max(b) * 4**depth for b in bases],
             True: [sum(b) * 4**depth for b in bases]}
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, {args.threads} threads; {args.data}: {len(ds)} remeshes, "
          f"{args.batches} random batches of {args.batch_size} (seed 0), {args.arch}, "
          f"depth {depth}, {args.repeats} repeats")
    all_bases = [b for bb in bases for b in bb]
    print(f"# base faces in these batches: p50 {np.median(all_bases):.0f}, "
          f"p90 {np.percentile(all_bases, 90):.0f}, max {max(all_bases)}")
    print("| layout | median s / step | faces run / step (median) | faces run / real faces |")
    print("|---|---|---|---|")
    for packed in (False, True):
        ratio = sum(faces[packed]) / sum(faces[True])
        print(f"| {'packed' if packed else 'padded'} | {statistics.median(times[packed]):.3f} | "
              f"{statistics.median(faces[packed]):,.0f} | {ratio:.2f} |")
    print(f"speed-up (padded / packed median): "
          f"{statistics.median(times[False]) / statistics.median(times[True]):.2f}x")


if __name__ == "__main__":
    main()
