# Scale-out on top of compose.yaml (docs/deploy.md "Replicas"): the edge as replicas sharing one
# Redis (edge_server.shared), behind nginx; the link and the host port go to the balancer.
#
#   docker compose -f compose.yaml -f compose.scale.yaml up --build
#
#   redis     the shared replay order, rate limits, frames and answers (AOF on a volume: the
#             replay state survives a restart)
#   edge      FCOOPER_EDGE_REPLICAS replicas (2), no host port of their own
#   balancer  nginx over the replicas                                         :8000
services:
  redis:
    image: ${FCOOPER_REDIS_IMAGE:-fcooper-redis:latest}
    build:
      context: deploy/redis
      dockerfile: ${FCOOPER_REDIS_DOCKERFILE:-Dockerfile}  # Dockerfile.debian: no registry
      network: ${FCOOPER_BUILD_NETWORK:-default}
      args:
        BASE: ${FCOOPER_BASE_IMAGE:-python:3.11-slim-bookworm}
    command:
      - redis-server
      # reachable on this compose's network only (no published port): Redis's protected mode,
      # which refuses every client but loopback when no password is set, would refuse the edges
      - --protected-mode
      - "no"
      - --appendonly
      - "yes"
      - --maxmemory
      - ${FCOOPER_REDIS_MAXMEMORY:-512mb}
      # the frame hashes expire and go first; the replay hashes never do
      - --maxmemory-policy
      - volatile-ttl
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 5s
    restart: unless-stopped

  edge:
    deploy:
      mode: replicated  # the default; podman-compose counts replicas only when it is said
      replicas: ${FCOOPER_EDGE_REPLICAS:-2}
    depends_on:
      redis:
        condition: service_healthy
    environment:
      FCOOPER_EDGE_REDIS_URL: redis://redis:6379/0
      # the replay state lives in Redis; one file written by every replica would not do
      FCOOPER_EDGE_REPLAY_FILE: !reset null
    ports: !reset []

  balancer:
    image: ${FCOOPER_BALANCER_IMAGE:-fcooper-balancer:latest}
    build:
      context: deploy/balancer
      dockerfile: ${FCOOPER_BALANCER_DOCKERFILE:-Dockerfile}  # Dockerfile.debian: no registry
      network: ${FCOOPER_BUILD_NETWORK:-default}
      args:
        BASE: ${FCOOPER_BASE_IMAGE:-python:3.11-slim-bookworm}
    depends_on:
      edge:
        condition: service_healthy
    ports:
      - "${FCOOPER_EDGE_PUBLISH:-8000}:8000"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8000/healthz"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s
    restart: unless-stopped

  prometheus:
    command:  # replaces compose.yaml's (a command is never merged)
      - --config.file=/etc/prometheus/prometheus-replicas.yml  # every replica, by DNS
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=7d

  link:
    command:  # replaces compose.yaml's (a command is never merged)
      - netem
      - proxy
      - --listen
      - 0.0.0.0:9000
      - --upstream
      - balancer:8000
      - --profile
      - ${FCOOPER_LINK_PROFILE:-dsrc-6}
    depends_on:
      balancer:
        condition: service_healthy

volumes:
  redis-data:
