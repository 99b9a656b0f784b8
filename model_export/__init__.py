"""SubdivNet in PyTorch: layers, networks, datasets, training, ONNX export (torch lives here only).

- ``layers``: MeshConv (order-invariant, kernel 3/5, dilation, stride 2), pooling, nearest /
  bilinear upsampling, feature propagation, masked BatchNorm and global pooling; ``reference``:
  slow per-face loops of each for tests.
- ``networks``: VGG classifier, U-Net, DeepLabv3+, embedder; ``net(feats, mask, *indices)`` with
  the index tensors in ``net.input_names[2:]`` order (``required_inputs(depth)``).
- ``data`` / ``train`` / ``config`` / ``losses``: ``subdivnet train``; ``export``: ``subdivnet
  export``; ``synthetic``: block-order sphere meshes for tests, tracing and benchmarks.

Importing this package (and ``model_export.cli``) does not import torch.
"""
