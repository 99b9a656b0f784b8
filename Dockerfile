# SubdivNet mesh service: python:3.11-slim, the `serve` extra only (no torch), numba kernels
# compiled at build, non-root, health-checked.
#   docker build -t subdivnet .
#   docker run -p 8000:8000 -v subdivnet-data:/data subdivnet
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
# dependencies first (cached layer), then the code; model_export/ (torch) and evaluation/
# (offline figures, matplotlib) are never copied
COPY pyproject.toml README.md ./
COPY remesh ./remesh
COPY service ./service
COPY batch ./batch
COPY onnxsession ./onnxsession
COPY subdivnet ./subdivnet
# the bundled models go into the package (subdivnet/models links to models/)
COPY models ./models
RUN pip install ".[serve]" && pip check

FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 \
    PATH=/opt/venv/bin:$PATH \
    NUMBA_CACHE_DIR=/opt/numba-cache \
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
    SUBDIVNET_GALLERY_DIR=/data/gallery
# libgomp: OpenMP runtime used by point-cloud-utils / scipy wheels
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 10001 --shell /usr/sbin/nologin subdivnet \
    && mkdir -p /data /opt/numba-cache /app && chown subdivnet:subdivnet /data /opt/numba-cache
COPY --from=build /opt/venv /opt/venv
WORKDIR /app
USER subdivnet
# compile (and cache) the numba kernels now, prove the image never imports torch and finds
# the bundled models
RUN python -c "import sys; from remesh.pipeline import warmup; warmup(); \
import service.app, service.jobs; assert 'torch' not in sys.modules and 'matplotlib' not in sys.modules; \
from service.config import DEFAULT_MODELS_DIR as M; assert (M / 'human-seg' / 'model.onnx').is_file(), M"
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=4s --start-period=60s --retries=3 \
    CMD python -c "import sys, urllib.request as u; \
sys.exit(u.urlopen('http://127.0.0.1:8000/healthz', timeout=3).status != 200)"
CMD ["subdivnet", "serve", "--host", "0.0.0.0", "--port", "8000"]
