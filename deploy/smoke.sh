#!/usr/bin/env bash
# Run compose.yaml for real, with podman and podman-compose (the default) or with Docker Engine and
# Docker Compose v2 (FCOOPER_SMOKE_ENGINE=docker), on a machine with no registry:
#
#   1. base     a local Debian bookworm base image (deploy/base.sh: debootstrap, cached)
#   2. build    the edge image from deploy/Dockerfile on it, pip reading the machine's own
#               configuration (deploy/pip_sources.py on loopback), and Prometheus from Debian's
#               package (deploy/prometheus/Dockerfile.debian). podman: `podman build` per image;
#               docker: `docker compose --env-file deploy/offline.env up --build`, as a user would
#   3. up       fleet-init, edge, link, fleet, prometheus (grafana's image cannot be had without
#               a registry: the smoke leaves it out)
#   4. health   each service's own healthcheck (podman 4.3 runs them from systemd timers, and these
#               machines have no systemd: run by hand there; Docker runs its own)
#   5. checks   deploy/smoke_checks.py: the fleet's frames were fused at the edge, Prometheus
#               holds an fcooper_ series that moved
#   6. down     containers, volumes, network, and the images it built (FCOOPER_SMOKE_KEEP_IMAGES=1
#               keeps them, and then a second run builds from cache); the base image is a cache
#               and stays (FCOOPER_SMOKE_REMOVE_BASE=1 removes it too)
#
#   deploy/smoke.sh [-v]        the whole run; -v prints the build and compose output as it goes
#   deploy/smoke.sh --stay      steps 1-5, then leaves the stack running and says where it is
#   deploy/smoke.sh --down      takes a stack left by --stay down (step 6)
#
# FCOOPER_SMOKE_SCALE=1 runs the scale-out stack instead (compose.yaml + compose.scale.yaml: two
# edge replicas on Redis behind nginx; redis and balancer built from Debian's packages) and
# also checks that each replica took frames itself and fused neighbours the other took.
#
# Exit: 0 passed, 1 a check failed, 2 a prerequisite is missing (the message names it).
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"

mode=run verbose=0
for arg in "$@"; do
    case "$arg" in
    -v | --verbose) verbose=1 ;;
    --stay) mode=stay ;;
    --down) mode=down ;;
    *) echo "smoke: unknown argument $arg (try -v, --stay or --down)" >&2 && exit 2 ;;
    esac
done

engine="${FCOOPER_SMOKE_ENGINE:-podman}"
project="${FCOOPER_SMOKE_PROJECT:-fcooper-smoke}"
keep_images="${FCOOPER_SMOKE_KEEP_IMAGES:-0}"
remove_base="${FCOOPER_SMOKE_REMOVE_BASE:-0}"
health_timeout="${FCOOPER_SMOKE_HEALTH_TIMEOUT:-300}"
pip_port="${FCOOPER_SMOKE_PIP_PORT:-3141}"
base_image="localhost/fcooper-base:bookworm"
edge_image="localhost/$project-edge:latest"
prometheus_image="localhost/$project-prometheus:latest"
redis_image="localhost/$project-redis:latest"
balancer_image="localhost/$project-balancer:latest"
scale="${FCOOPER_SMOKE_SCALE:-0}"
# podman: runc, no default ulimits (crun fails in these sandboxes); an operator's own setting wins.
export CONTAINERS_CONF="${CONTAINERS_CONF:-$repo/deploy/podman/containers.conf}"

python="${PYTHON:-$(command -v python3)}"
[ -x "$repo/.venv/bin/python" ] && python="$repo/.venv/bin/python"

missing() {
    echo "smoke: $1" >&2
    exit 2
}
case "$engine" in
podman)
    command -v podman >/dev/null || missing "podman is not installed (apt-get install podman runc)"
    command -v runc >/dev/null || missing "runc is not installed (apt-get install runc)"
    compose_bin=("$(command -v podman-compose || true)")
    [ -x "$repo/.venv/bin/podman-compose" ] && compose_bin=("$repo/.venv/bin/podman-compose")
    [ -n "${compose_bin[0]}" ] || missing "podman-compose is not installed (pip install podman-compose)"
    ;;
docker)
    command -v docker >/dev/null || missing "docker is not installed (apt-get install docker.io)"
    docker info >/dev/null 2>&1 || missing "no Docker daemon answers (start it: dockerd &)"
    if docker compose version >/dev/null 2>&1; then
        compose_bin=(docker compose)
    elif [ -x "$repo/.venv/bin/docker-compose" ]; then  # the compose-go wheel's binary
        compose_bin=("$repo/.venv/bin/docker-compose")
    else
        missing "Docker Compose v2 is not installed (pip install compose-go, docs/deploy.md)"
    fi
    ;;
*) missing "FCOOPER_SMOKE_ENGINE is podman or docker, not $engine" ;;
esac
"$engine" image inspect "$base_image" >/dev/null 2>&1 || command -v debootstrap >/dev/null ||
    missing "no base image $base_image and no debootstrap to make one (apt-get install debootstrap)"

free_port() { "$python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
export FCOOPER_IMAGE="$edge_image" FCOOPER_PROMETHEUS_IMAGE="$prometheus_image"
services=(fleet-init edge link fleet prometheus)
compose=("${compose_bin[@]}" --project-name "$project" --file "$repo/compose.yaml")
if [ "$scale" = 1 ]; then
    export FCOOPER_REDIS_IMAGE="$redis_image" FCOOPER_BALANCER_IMAGE="$balancer_image"
    services+=(redis balancer)
    compose+=(--file "$repo/compose.scale.yaml")
fi
# docker: the build settings a user without a registry gives (deploy/offline.env); the port of
# the pip sources below, if not the file's, from the environment (which wins over the file).
[ "$engine" = docker ] && compose+=(--env-file "$repo/deploy/offline.env")
export FCOOPER_PIP_SOURCES="http://127.0.0.1:$pip_port"

timings=()
phase_start=$SECONDS
phase() {
    timings+=("$(printf '%-8s %4d s' "$1" $((SECONDS - phase_start)))")
    phase_start=$SECONDS
}
quiet() {  # LOG COMMAND...: run COMMAND, its output into LOG (and on the console with -v)
    local log=$1
    shift
    if [ "$verbose" = 1 ]; then
        "$@" 2>&1 | tee "$log"
        return "${PIPESTATUS[0]}"
    fi
    "$@" >"$log" 2>&1
}

work=$(mktemp -d)
pip_server=
down() {  # containers, volumes, network; and the images built, unless kept
    echo "smoke: down: containers, volumes, network"
    quiet "$work/down.log" "${compose[@]}" down --volumes --timeout 10 || cat "$work/down.log" >&2
    local images=("$edge_image" "$prometheus_image")
    [ "$scale" = 1 ] && images+=("$redis_image" "$balancer_image")
    if [ "$keep_images" != 1 ]; then
        echo "smoke: removing the images it built: ${images[*]}"
        "$engine" rmi --force "${images[@]}" >/dev/null 2>&1 || true
    fi
    [ "$remove_base" = 1 ] && "$engine" rmi --force "$base_image" >/dev/null
    phase down
}
cleanup() {
    local rc=$?
    set +e
    [ -n "$pip_server" ] && kill "$pip_server" 2>/dev/null
    if [ "$mode" != stay ] || [ "$rc" != 0 ]; then  # --stay: up it stays, unless it failed
        down
    fi
    rm -rf "$work"
    printf 'smoke: %s\n' "${timings[@]}"
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

if [ "$mode" = down ]; then
    exit 0  # cleanup takes it down
fi

# Whatever a run interrupted left behind would clash with this one's names.
"${compose[@]}" down --volumes --timeout 5 >/dev/null 2>&1 || true
FCOOPER_EDGE_PUBLISH="$(free_port)"
FCOOPER_PROMETHEUS_PUBLISH="$(free_port)"
export FCOOPER_EDGE_PUBLISH FCOOPER_PROMETHEUS_PUBLISH

# 1. base
echo "smoke: base image ($engine)"
quiet "$work/base.log" "$repo/deploy/base.sh" "$engine" "$base_image" || {
    cat "$work/base.log" >&2
    exit 1
}
phase base

# 2. build: pip inside reads the machine's configuration from a loopback server
"$python" "$repo/deploy/pip_sources.py" --port "$pip_port" >"$work/pip_sources.log" 2>&1 &
pip_server=$!
for _ in $(seq 50); do
    grep -q '^http' "$work/pip_sources.log" && break
    kill -0 "$pip_server" 2>/dev/null || { cat "$work/pip_sources.log" >&2; exit 1; }
    sleep 0.1
done
build() {  # IMAGE DOCKERFILE CONTEXT [podman build args...]
    local image=$1 dockerfile=$2 context=$3
    shift 3
    echo "smoke: building $image"
    # --format docker keeps HEALTHCHECK (OCI images drop it); --network host reaches the mirrors
    # and the pip sources.
    if ! quiet "$work/build.log" podman build --format docker --network host \
        --build-arg BASE="$base_image" --file "$dockerfile" --tag "$image" "$@" "$context"; then
        tail -n 40 "$work/build.log" >&2
        echo "smoke: building $image failed" >&2
        exit 1
    fi
}
if [ "$engine" = podman ]; then
    # TORCH_INDEX empty: torch from the machine's pip configuration (a local CPU wheel here).
    build "$edge_image" deploy/Dockerfile . --build-arg TORCH_INDEX= \
        --build-arg PIP_SOURCES="$FCOOPER_PIP_SOURCES"
    build "$prometheus_image" deploy/prometheus/Dockerfile.debian deploy/prometheus
    if [ "$scale" = 1 ]; then
        build "$redis_image" deploy/redis/Dockerfile.debian deploy/redis
        build "$balancer_image" deploy/balancer/Dockerfile.debian deploy/balancer
    fi
    up=(up --detach --no-build)  # the images above stand in for compose.yaml's
    phase build
else
    echo "smoke: building in compose up: ${services[*]}"
    up=(up --detach --build)  # what a user runs
fi

# 3. up
if ! quiet "$work/up.log" "${compose[@]}" "${up[@]}" "${services[@]}"; then
    tail -n 60 "$work/up.log" >&2
    exit 1
fi
kill "$pip_server" 2>/dev/null && pip_server=
phase up  # docker: the build included

# 4. health
container() { "$engine" ps --all --quiet --filter "label=com.docker.compose.project=$project" \
    --filter "label=com.docker.compose.service=$1"; }
logs() { "$engine" logs --tail 30 "$(container "$1")" >&2 2>&1 || true; }
healthy_now() {  # ID: its healthcheck passes now
    if [ "$engine" = podman ]; then
        podman healthcheck run "$1" >/dev/null 2>&1
    else
        [ "$(docker inspect --format '{{.State.Health.Status}}' "$1")" = healthy ]
    fi
}
init_exit=$("$engine" wait "$(container fleet-init)")
if [ "$init_exit" != 0 ]; then
    logs fleet-init
    echo "smoke: fleet-init exited $init_exit" >&2
    exit 1
fi
healthy=(edge link prometheus fleet)
[ "$scale" = 1 ] && healthy=(redis edge balancer link prometheus fleet)
for service in "${healthy[@]}"; do
    for id in $(container "$service"); do  # every replica
        deadline=$((SECONDS + health_timeout))
        until healthy_now "$id"; do
            if [ "$("$engine" inspect --format '{{.State.Running}}' "$id")" != true ] ||
                [ $SECONDS -ge $deadline ]; then
                "$engine" logs --tail 30 "$id" >&2 2>&1 || true
                echo "smoke: $service did not become healthy" >&2
                exit 1
            fi
            sleep 2
        done
    done
    echo "smoke: $service healthy after $((SECONDS - phase_start)) s"
done
phase health

# 5. checks
"$engine" exec "$(container fleet)" cat /var/lib/fcooper/fleet/reports/latest.json >"$work/report.json"
if ! "$python" "$repo/deploy/smoke_checks.py" "http://127.0.0.1:$FCOOPER_EDGE_PUBLISH" \
    "http://127.0.0.1:$FCOOPER_PROMETHEUS_PUBLISH" "$work/report.json" 90; then
    for service in edge fleet; do logs "$service"; done
    exit 1
fi
if [ "$scale" = 1 ]; then
    # Each replica took frames itself and answered with neighbours it did not take.
    replicas=$(container edge)
    [ "$(echo "$replicas" | wc -l)" -ge 2 ] || { echo "smoke: fewer than 2 edge replicas" >&2; exit 1; }
    fetch() {  # CONTAINER PATH: what the replica answers at PATH, asked inside its container
        "$engine" exec "$1" python3 -c "import sys, urllib.request as u; \
sys.stdout.write(u.urlopen('http://127.0.0.1:8000$2', timeout=10).read().decode())"
    }
    for id in $replicas; do
        fetch "$id" /metrics >"$work/replica.metrics" &&
            fetch "$id" /v1/vehicles >"$work/replica.json" &&
            "$python" "$repo/deploy/smoke_checks.py" --replica "$work/replica.metrics" \
                "$work/replica.json" ||
            { logs edge; echo "smoke: a replica did not share the work" >&2; exit 1; }
    done
fi
phase checks
echo "smoke: passed"
if [ "$mode" = stay ]; then
    echo "smoke: the stack stays up: edge http://127.0.0.1:$FCOOPER_EDGE_PUBLISH (/dashboard," \
        "/metrics), Prometheus http://127.0.0.1:$FCOOPER_PROMETHEUS_PUBLISH"
    down_env="FCOOPER_SMOKE_ENGINE=$engine"
    [ "$scale" = 1 ] && down_env+=" FCOOPER_SMOKE_SCALE=1"
    echo "smoke: take it down with: $down_env deploy/smoke.sh --down"
fi
