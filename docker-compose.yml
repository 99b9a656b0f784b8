# The service with the distributed gallery backend (Qdrant).
#   SUBDIVNET_API_KEY=change-me docker compose up --build
# Scale out: run more `subdivnet` replicas behind a load balancer; they are stateless (the
# gallery lives in Qdrant), each with one worker per core: deploy/compose.replicas.yml and
# docs/deploy.md.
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
    build: .
    image: subdivnet:latest
    restart: unless-stopped
    depends_on:
      - qdrant
    ports:
      - "8000:8000"
    environment:
      SUBDIVNET_GALLERY_BACKEND: qdrant
      SUBDIVNET_QDRANT_URL: http://qdrant:6333
      SUBDIVNET_API_KEY: ${SUBDIVNET_API_KEY:?set SUBDIVNET_API_KEY for gallery writes}
      SUBDIVNET_WORKERS: ${SUBDIVNET_WORKERS:-2}
      SUBDIVNET_REQUEST_TIMEOUT_S: ${SUBDIVNET_REQUEST_TIMEOUT_S:-30}
    volumes:
      - subdivnet-data:/data

volumes:
  qdrant-data:
  subdivnet-data:
