# adagrid: the API, Redis and tile workers.
#
#   docker compose up --build --scale worker=4
#   curl -s localhost:8000/v1/health
#
# Settings are ADAGRID_* environment variables (service/settings.py); put them
# in a .env file beside this one, e.g. ADAGRID_API_KEYS=key1,key2.

x-adagrid: &adagrid
  build: .
  image: adagrid:latest
  restart: unless-stopped
  environment:
    ADAGRID_REDIS_URL: redis://redis:6379/0
    ADAGRID_QUEUE: adagrid
    ADAGRID_API_KEYS: ${ADAGRID_API_KEYS:-}
    ADAGRID_LEASE_S: ${ADAGRID_LEASE_S:-10}
  depends_on:
    redis:
      condition: service_healthy

services:
  redis:
    image: redis:7-alpine
    # Persistence on: append-only file fsynced every second, plus RDB snapshots.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", "300", "10"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    <<: *adagrid
    command: ["uvicorn", "--factory", "service.main:create_app", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "${ADAGRID_PORT:-8000}:8000"
    # Readiness: /v1/health is 503 while Redis or every worker is out of reach
    # (nothing could render); /v1/live is 200 while the process serves.
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/v1/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 5

  # Scalable: no container name, no published port.  `--scale worker=N`.
  worker:
    <<: *adagrid
    # Each container runs one one-thread worker process per core it sees (the
    # measured best: README, "Threads and processes"); with several containers
    # on one host, give each a share, e.g. command: ["adagrid", "worker", "--processes", "2"].
    command: ["adagrid", "worker"]
    stop_grace_period: 30s

volumes:
  redis-data:
