# The F-Cooper stack: `docker compose up` from a clone (docs/deploy.md; podman: deploy/smoke.sh).
#
#   fleet-init  one-shot: simulates the fleet's scene, makes its key pairs, enrols the public keys
#   edge        edge-server: signed uploads, capture-slot fusion, /metrics     :8000
#   link        netem proxy: the shared 6 Mbit/s DSRC channel in front of the edge
#   fleet       vehicle-client replaying the scene through the link, in a loop
#   prometheus  scrapes the edge                                               :9090
#   grafana     the F-Cooper dashboard on Prometheus (anonymous viewer)        :3000
#
# Named volumes only, no host paths: configuration is baked into the images (deploy/), keys and
# the scene are made on the first start into volumes (`docker compose down -v` forgets them).
name: fcooper

x-fcooper-image: &fcooper-image
  # One image runs the edge, the link, the fleet and its init (one Python package). The edge
  # service builds it.
  image: ${FCOOPER_IMAGE:-fcooper-edge:latest}

x-fcooper-built: &fcooper-built
  # The services that run that image without building it: never pulled (Docker Compose would
  # try a registry first, and print its refusal, before the edge's build makes the image).
  <<: *fcooper-image
  pull_policy: never

x-python-healthcheck: &python-healthcheck
  interval: 10s
  timeout: 5s
  retries: 3

services:
  fleet-init:
    <<: *fcooper-built
    command: ["/opt/fcooper/bin/init.sh"]
    environment:
      FCOOPER_FLEET_SCENARIO: ${FCOOPER_FLEET_SCENARIO:-multi-lane}
      FCOOPER_FLEET_VEHICLES: ${FCOOPER_FLEET_VEHICLES:-3}
      FCOOPER_FLEET_FRAMES: ${FCOOPER_FLEET_FRAMES:-5}
      FCOOPER_FLEET_SEED: ${FCOOPER_FLEET_SEED:-20000}
    volumes:
      - fleet-data:/var/lib/fcooper/fleet
      - edge-keys:/var/lib/fcooper/edge-keys
    healthcheck:
      disable: true  # one-shot; the image's HEALTHCHECK is the edge's
    restart: "no"

  edge:
    <<: *fcooper-image
    build:
      context: .
      dockerfile: deploy/Dockerfile
      network: ${FCOOPER_BUILD_NETWORK:-default}  # host: a build that reads deploy/pip_sources.py
      args:
        BASE: ${FCOOPER_BASE_IMAGE:-python:3.11-slim-bookworm}
        TORCH_INDEX: ${FCOOPER_TORCH_INDEX-https://download.pytorch.org/whl/cpu}  # empty: pip's own
        PIP_SOURCES: ${FCOOPER_PIP_SOURCES:-}
    depends_on:
      fleet-init:
        condition: service_completed_successfully
    environment:
      # Every `edge-server serve` option is an FCOOPER_EDGE_* variable (docs/edge.md).
      FCOOPER_EDGE_SLOT_WAIT: ${FCOOPER_EDGE_SLOT_WAIT:-0.5}  # 3 cars on one DSRC channel
      FCOOPER_EDGE_LOG_LEVEL: ${FCOOPER_EDGE_LOG_LEVEL:-info}
      # who may read vehicle positions, detections and the dashboard's data without the read
      # token: here the host (through the published port) and this compose's networks, which
      # stand for the roadside LAN; on a real unit, the LAN only, never the radio side
      FCOOPER_EDGE_READ_FROM: ${FCOOPER_EDGE_READ_FROM:-127.0.0.0/8,::1/128,10.0.0.0/8,172.16.0.0/12,192.168.0.0/16}
      # each vehicle's last seq and time, so that a restart takes no replayed frame
      FCOOPER_EDGE_REPLAY_FILE: /var/lib/fcooper/edge-state/replay.json
    volumes:
      - edge-keys:/var/lib/fcooper/edge-keys:ro  # public keys only
      - edge-state:/var/lib/fcooper/edge-state
    ports:
      - "${FCOOPER_EDGE_PUBLISH:-8000}:8000"
    healthcheck:
      <<: *python-healthcheck
      test:
        - CMD
        - python3
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4)"
      start_period: 60s
    restart: unless-stopped

  link:
    <<: *fcooper-built
    command:
      - netem
      - proxy
      - --listen
      - 0.0.0.0:9000
      - --upstream
      - edge:8000
      - --profile
      - ${FCOOPER_LINK_PROFILE:-dsrc-6}
    depends_on:
      edge:
        condition: service_healthy
    healthcheck:
      <<: *python-healthcheck
      test:
        - CMD
        - python3
        - -c
        - "import socket; socket.create_connection(('127.0.0.1', 9000), timeout=4).close()"
      start_period: 10s
    restart: unless-stopped

  fleet:
    <<: *fcooper-built
    command: ["/opt/fcooper/bin/run.sh"]
    depends_on:
      fleet-init:
        condition: service_completed_successfully
      edge:
        condition: service_healthy
      link:
        condition: service_healthy
    environment:
      FCOOPER_FLEET_SERVER: http://link:9000
      FCOOPER_FLEET_MODE: ${FCOOPER_FLEET_MODE:-vff}
      FCOOPER_FLEET_RUNS: ${FCOOPER_FLEET_RUNS:-0}
      FCOOPER_FLEET_PAUSE_S: ${FCOOPER_FLEET_PAUSE_S:-2}
    volumes:
      - fleet-data:/var/lib/fcooper/fleet  # scene, private keys, reports
    healthcheck:
      <<: *python-healthcheck
      test: ["CMD", "python3", "/opt/fcooper/bin/healthcheck.py"]
      start_period: 120s
    restart: on-failure  # FCOOPER_FLEET_RUNS > 0: a finite fleet stays done

  prometheus:
    image: ${FCOOPER_PROMETHEUS_IMAGE:-fcooper-prometheus:latest}
    build:
      context: deploy/prometheus
      dockerfile: ${FCOOPER_PROMETHEUS_DOCKERFILE:-Dockerfile}  # Dockerfile.debian: no registry
      network: ${FCOOPER_BUILD_NETWORK:-default}
      args:
        BASE: ${FCOOPER_BASE_IMAGE:-python:3.11-slim-bookworm}
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=7d
    depends_on:
      edge:
        condition: service_healthy
    volumes:
      - prometheus-data:/prometheus
    ports:
      # loopback only by default: a roadside unit's monitoring is not for the road to read
      - "${FCOOPER_PROMETHEUS_PUBLISH:-127.0.0.1:9090}:9090"
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/ready"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s
    restart: unless-stopped

  grafana:
    image: ${FCOOPER_GRAFANA_IMAGE:-fcooper-grafana:latest}
    build:
      context: deploy/grafana
    depends_on:
      prometheus:
        condition: service_healthy
    environment:
      # Unset: Grafana's admin/admin, which it makes you change at the first login.
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana-dashboards/fcooper.json
    volumes:
      - grafana-data:/var/lib/grafana
    ports:
      - "${FCOOPER_GRAFANA_PUBLISH:-127.0.0.1:3000}:3000"
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s
    restart: unless-stopped

volumes:
  edge-keys:
  edge-state:
  fleet-data:
  prometheus-data:
  grafana-data:
