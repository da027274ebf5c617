# The job service as containers: Redis, the API, CPU workers that scale,
# an optional GPU worker and an optional MinIO for S3 storage.
#
#   cp .env.example .env                 # then set SELFSAMPLE_API_KEYS at least
#   docker compose up -d --build --scale worker=2
#   docker compose --profile gpu up -d   # + a worker on the host's GPU
#   docker compose --profile s3 up -d    # + MinIO (set SELFSAMPLE_STORAGE_URL=s3://...)
#
# Every setting is an environment variable with its default written here and
# documented in .env.example; docs/deployment.md explains both topologies
# (one workstation; API host + worker machines).

x-app: &app
  image: ${IMAGE:-selfsample:latest}
  build:
    context: .
    args:
      TORCH_VARIANT: cpu
  restart: unless-stopped
  volumes:
    - jobs:/data
  environment: &app-env
    SELFSAMPLE_REDIS_URL: ${SELFSAMPLE_REDIS_URL:-redis://redis:6379/0}
    SELFSAMPLE_STORAGE_URL: ${SELFSAMPLE_STORAGE_URL:-/data/jobs}
    SELFSAMPLE_API_KEYS: ${SELFSAMPLE_API_KEYS:-}
    SELFSAMPLE_ADMIN_KEYS: ${SELFSAMPLE_ADMIN_KEYS:-}
    SELFSAMPLE_ALLOW_ANONYMOUS: ${SELFSAMPLE_ALLOW_ANONYMOUS:-false}
    SELFSAMPLE_MAX_UPLOAD_BYTES: ${SELFSAMPLE_MAX_UPLOAD_BYTES:-536870912}
    SELFSAMPLE_MAX_POINTS: ${SELFSAMPLE_MAX_POINTS:-10000000}
    SELFSAMPLE_JOB_TIMEOUT: ${SELFSAMPLE_JOB_TIMEOUT:-43200}
    SELFSAMPLE_DEVICE: ${SELFSAMPLE_DEVICE:-auto}
    SELFSAMPLE_QUEUE_NAME: ${SELFSAMPLE_QUEUE_NAME:-selfsample}
    SELFSAMPLE_MAX_RETRIES: ${SELFSAMPLE_MAX_RETRIES:-3}
    SELFSAMPLE_CHECKPOINT_INTERVAL: ${SELFSAMPLE_CHECKPOINT_INTERVAL:-200}
    SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS: ${SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS:-}
    SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS: ${SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS:-}
    SELFSAMPLE_WEBHOOK_ALLOWED_PORTS: ${SELFSAMPLE_WEBHOOK_ALLOWED_PORTS:-80,443}
    SELFSAMPLE_WEBHOOK_SECRET: ${SELFSAMPLE_WEBHOOK_SECRET:-}
    SELFSAMPLE_WEBHOOK_ATTEMPTS: ${SELFSAMPLE_WEBHOOK_ATTEMPTS:-4}
    SELFSAMPLE_WEBHOOK_TIMEOUT: ${SELFSAMPLE_WEBHOOK_TIMEOUT:-5}
    SELFSAMPLE_WEBHOOK_BACKOFF: ${SELFSAMPLE_WEBHOOK_BACKOFF:-1}
    # Retention: the workers remove finished jobs (records and files) this many
    # days after they finished, sweeping every SELFSAMPLE_GC_INTERVAL seconds
    # (one worker per interval); 0 keeps them until deleted.
    SELFSAMPLE_RETENTION_DAYS: ${SELFSAMPLE_RETENTION_DAYS:-7}
    SELFSAMPLE_GC_INTERVAL: ${SELFSAMPLE_GC_INTERVAL:-3600}
    AWS_ENDPOINT_URL_S3: ${AWS_ENDPOINT_URL_S3:-}
    AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID:-}
    AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY:-}
    AWS_DEFAULT_REGION: ${AWS_DEFAULT_REGION:-us-east-1}

x-worker: &worker
  <<: *app
  # The standard RQ command, configured by the SELFSAMPLE_* variables: the
  # same command a worker on another machine runs, and the one the tests start.
  command: ["rq", "worker", "-c", "worker.rqconfig", "-w", "worker.rqworker.Worker"]
  init: true
  # A stopped worker finishes its current job if it can; past this grace the
  # job is killed and re-queued, and another worker resumes its checkpoint.
  stop_grace_period: 60s
  depends_on:
    redis:
      condition: service_healthy
  healthcheck:
    # Healthy while this container's worker is registered with RQ (its
    # heartbeat keeps the registration alive).
    test:
      - CMD
      - python
      - -c
      - >-
        import socket, sys; from redis import Redis; from rq import Worker;
        from worker.settings import get_settings as s;
        r = Redis.from_url(s().redis_url);
        sys.exit(0 if any(w.hostname == socket.gethostname() for w in Worker.all(r)) else 1)
    interval: 30s
    timeout: 10s
    start_period: 30s
    retries: 3

services:
  redis:
    image: redis:7.4-alpine
    # AOF so queued jobs and job records survive a restart; noeviction so a
    # full Redis refuses writes instead of silently dropping queued jobs.
    command:
      - sh
      - -c
      - >-
        exec redis-server --appendonly yes --appendfsync everysec
        --maxmemory "$${REDIS_MAXMEMORY}" --maxmemory-policy noeviction
        --requirepass "$${REDIS_PASSWORD}"
    environment:
      REDIS_MAXMEMORY: ${REDIS_MAXMEMORY:-1gb}
      REDIS_PASSWORD: ${REDIS_PASSWORD:-}
    volumes:
      - redis-data:/data
    # Loopback only by default; workers on other machines need
    # REDIS_BIND=0.0.0.0 and a REDIS_PASSWORD (docs/deployment.md).
    ports:
      - "${REDIS_BIND:-127.0.0.1}:${REDIS_PORT:-6379}:6379"
    healthcheck:
      test:
        - CMD-SHELL
        - '[ -z "$$REDIS_PASSWORD" ] || export REDISCLI_AUTH="$$REDIS_PASSWORD"; redis-cli ping | grep -q PONG'
      interval: 10s
      timeout: 5s
      retries: 5
    restart: unless-stopped

  api:
    <<: *app
    ports:
      - "${API_BIND:-0.0.0.0}:${API_PORT:-8000}:8000"
    depends_on:
      redis:
        condition: service_healthy
    # The image's HEALTHCHECK (GET /healthz) applies.

  worker:
    <<: *worker

  gpu-worker:
    <<: *worker
    image: ${CUDA_IMAGE:-selfsample:cuda}
    build:
      context: .
      args:
        TORCH_VARIANT: ${TORCH_CUDA_VARIANT:-cu128}
    profiles: ["gpu"]
    environment:
      <<: *app-env
      SELFSAMPLE_DEVICE: cuda
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  minio:
    image: ${MINIO_IMAGE:-quay.io/minio/minio:RELEASE.2025-04-22T22-12-26Z}
    profiles: ["s3"]
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-selfsample}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-}
    volumes:
      - minio-data:/data
    ports:
      - "${MINIO_BIND:-127.0.0.1}:${MINIO_PORT:-9000}:9000"
      - "127.0.0.1:${MINIO_CONSOLE_PORT:-9001}:9001"
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 10s
      timeout: 5s
      retries: 5
    restart: unless-stopped

  # Creates the bucket once MinIO answers, then exits.
  minio-init:
    image: ${MINIO_MC_IMAGE:-quay.io/minio/mc:RELEASE.2025-04-16T18-13-26Z}
    profiles: ["s3"]
    depends_on:
      minio:
        condition: service_healthy
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-selfsample}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-}
      S3_BUCKET: ${S3_BUCKET:-selfsample}
    entrypoint:
      - sh
      - -c
      - >-
        mc alias set local http://minio:9000 "$${MINIO_ROOT_USER}" "$${MINIO_ROOT_PASSWORD}"
        && mc mb --ignore-existing "local/$${S3_BUCKET}"
    restart: "no"

volumes:
  jobs:
  redis-data:
  minio-data:
