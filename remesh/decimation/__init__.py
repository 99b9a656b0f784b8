"""The numba kernels of the base-mesh decimation (stage 4 of the remesher), private to
:mod:`remesh.maps`, which is their one entry point (``decimate``, ``SelfParameterization``):

- ``geometry``: quadrics, triangle quality, normals, LSCM coefficients, the best collapse point;
- ``kernels``: the collapse state (mesh, heap, counters) and its layout;
- ``collapse``: one collapse with its checks and chart records, and the collapse loop;
- ``query``: the walk of a point back over the recorded charts (coarse -> fine).
"""
