# N service replicas behind one load balancer (HAProxy), sharing one Qdrant (docs/deploy.md).
#   SUBDIVNET_API_KEY=change-me docker compose -f deploy/compose.replicas.yml up --build --scale subdivnet=3
# Per replica: its worker processes, admission queue, loaded models, metrics.
# Shared: the galleries (Qdrant), the models (baked into the one image).
services:
  qdrant:
    # keep within one minor version of qdrant-client (1.20.x, pyproject.toml)
    image: qdrant/qdrant:v1.20.0
    restart: unless-stopped
    volumes:
      - qdrant-data:/qdrant/storage
    expose:
      - "6333"

  subdivnet:
    build: ..
    image: subdivnet:latest
    restart: unless-stopped
    depends_on:
      - qdrant
    # no published port: only the load balancer reaches the replicas
    expose:
      - "8000"
    environment:
      SUBDIVNET_GALLERY_BACKEND: qdrant
      SUBDIVNET_QDRANT_URL: http://qdrant:6333
      # HNSW search (Qdrant's index) instead of exact scans: what a large gallery needs
      SUBDIVNET_QDRANT_EXACT: "false"
      SUBDIVNET_API_KEY: ${SUBDIVNET_API_KEY:?set SUBDIVNET_API_KEY for gallery writes}
      # one worker per core the replica gets (cpus below); the queue bounds its latency
      SUBDIVNET_WORKERS: ${SUBDIVNET_WORKERS:-2}
      SUBDIVNET_MAX_QUEUE: ${SUBDIVNET_MAX_QUEUE:-4}
      SUBDIVNET_REQUEST_TIMEOUT_S: ${SUBDIVNET_REQUEST_TIMEOUT_S:-30}
    deploy:
      replicas: ${REPLICAS:-2}
      resources:
        limits:
          cpus: "${SUBDIVNET_WORKERS:-2}"
          memory: 4g

  lb:
    image: haproxy:3.2
    restart: unless-stopped
    depends_on:
      - subdivnet
    ports:
      - "8000:8000"
    volumes:
      - ./haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro

volumes:
  qdrant-data:
