#!/usr/bin/env bash
# Run compose.yaml for real with podman, on a machine with no Docker engine and no registry:
#
#   1. base     a local Debian bookworm base image (deploy/base.sh: debootstrap, cached)
#   2. build    the edge image from deploy/Dockerfile on it (pip: the machine's configuration),
#               and Prometheus from Debian's package (deploy/prometheus/Dockerfile.debian)
#   3. up       podman-compose: fleet-init, edge, link, fleet, prometheus (grafana's image cannot
#               be had without a registry: the smoke leaves it out)
#   4. health   each service's own healthcheck, run by hand (podman 4.3 runs them from systemd
#               timers, and these machines have no systemd)
#   5. checks   deploy/smoke_checks.py: the fleet's frames were fused at the edge, Prometheus
#               holds an fcooper_ series that moved
#   6. down     containers, volumes, network, and the images it built (FCOOPER_SMOKE_KEEP_IMAGES=1
#               keeps them, and then a second run skips the build); the base image is a cache
#               and stays (FCOOPER_SMOKE_REMOVE_BASE=1 removes it too)
#
# FCOOPER_SMOKE_SCALE=1 runs the scale-out stack instead (compose.yaml + compose.scale.yaml: two
# edge replicas on Redis behind nginx; redis and balancer built from Debian's packages) and
# also checks that each replica took frames itself and fused neighbours the other took.
#
# Exit: 0 passed, 1 a check failed, 2 a prerequisite is missing (the message names it).
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"

project="${FCOOPER_SMOKE_PROJECT:-fcooper-smoke}"
keep_images="${FCOOPER_SMOKE_KEEP_IMAGES:-0}"
remove_base="${FCOOPER_SMOKE_REMOVE_BASE:-0}"
health_timeout="${FCOOPER_SMOKE_HEALTH_TIMEOUT:-300}"
base_image="localhost/fcooper-base:bookworm"
edge_image="localhost/$project-edge:latest"
prometheus_image="localhost/$project-prometheus:latest"
redis_image="localhost/$project-redis:latest"
balancer_image="localhost/$project-balancer:latest"
scale="${FCOOPER_SMOKE_SCALE:-0}"
# runc, no default ulimits (crun fails in these sandboxes); an operator's own setting wins.
export CONTAINERS_CONF="${CONTAINERS_CONF:-$repo/deploy/podman/containers.conf}"

python="${PYTHON:-$(command -v python3)}"
[ -x "$repo/.venv/bin/python" ] && python="$repo/.venv/bin/python"
compose_bin="$(command -v podman-compose || true)"
[ -x "$repo/.venv/bin/podman-compose" ] && compose_bin="$repo/.venv/bin/podman-compose"

missing() {
    echo "smoke: $1" >&2
    exit 2
}
command -v podman >/dev/null || missing "podman is not installed (apt-get install podman runc)"
command -v runc >/dev/null || missing "runc is not installed (apt-get install runc)"
[ -n "$compose_bin" ] || missing "podman-compose is not installed (pip install podman-compose)"
podman image exists "$base_image" || command -v debootstrap >/dev/null ||
    missing "no base image $base_image and no debootstrap to make one (apt-get install debootstrap)"

free_port() { "$python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
export FCOOPER_IMAGE="$edge_image" FCOOPER_PROMETHEUS_IMAGE="$prometheus_image"
FCOOPER_EDGE_PUBLISH="$(free_port)"
FCOOPER_PROMETHEUS_PUBLISH="$(free_port)"
export FCOOPER_EDGE_PUBLISH FCOOPER_PROMETHEUS_PUBLISH
services=(fleet-init edge link fleet prometheus)
compose=("$compose_bin" --project-name "$project" --file "$repo/compose.yaml")
if [ "$scale" = 1 ]; then
    export FCOOPER_REDIS_IMAGE="$redis_image" FCOOPER_BALANCER_IMAGE="$balancer_image"
    services+=(redis balancer)
    compose+=(--file "$repo/compose.scale.yaml")
fi

timings=()
phase_start=$SECONDS
phase() {
    timings+=("$(printf '%-8s %4d s' "$1" $((SECONDS - phase_start)))")
    phase_start=$SECONDS
}

work=$(mktemp -d)
built=()
cleanup() {
    local rc=$?
    set +e
    echo "smoke: down: containers, volumes, network"
    "${compose[@]}" down --volumes --timeout 10 >"$work/down.log" 2>&1 || cat "$work/down.log" >&2
    if [ "$keep_images" != 1 ] && [ "${#built[@]}" -gt 0 ]; then
        echo "smoke: removing the images it built: ${built[*]}"
        podman rmi --force "${built[@]}" >/dev/null
    fi
    [ "$remove_base" = 1 ] && podman rmi --force "$base_image" >/dev/null
    rm -rf "$work"
    phase down
    printf 'smoke: %s\n' "${timings[@]}"
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# Whatever a run interrupted left behind would clash with this one's names.
"${compose[@]}" down --volumes --timeout 5 >/dev/null 2>&1 || true

# 1. base
echo "smoke: base image"
"$repo/deploy/base.sh" "$base_image" >/dev/null
phase base

# 2. build
build() {  # IMAGE DOCKERFILE CONTEXT [podman build args...]
    local image=$1 dockerfile=$2 context=$3
    shift 3
    if [ "$keep_images" = 1 ] && podman image exists "$image"; then
        echo "smoke: $image kept from an earlier run (FCOOPER_SMOKE_KEEP_IMAGES=1)"
        return
    fi
    echo "smoke: building $image"
    built+=("$image")
    # --format docker keeps HEALTHCHECK (OCI images drop it); --network host reaches the mirrors.
    if ! podman build --format docker --network host --build-arg BASE="$base_image" \
        --file "$dockerfile" --tag "$image" "$@" "$context" >"$work/build.log" 2>&1; then
        tail -n 40 "$work/build.log" >&2
        echo "smoke: building $image failed" >&2
        exit 1
    fi
}
mapfile -t pip_mounts < <("$python" "$repo/deploy/podman/pip_mounts.py" "$work/pip.conf")
# TORCH_INDEX empty: torch from the machine's pip configuration (a local CPU wheel here).
build "$edge_image" deploy/Dockerfile . --build-arg TORCH_INDEX= "${pip_mounts[@]}"
build "$prometheus_image" deploy/prometheus/Dockerfile.debian deploy/prometheus
if [ "$scale" = 1 ]; then
    build "$redis_image" deploy/redis/Dockerfile.debian deploy/redis
    build "$balancer_image" deploy/balancer/Dockerfile.debian deploy/balancer
fi
phase build

# 3. up (no build: the images above stand in for compose.yaml's)
echo "smoke: up: ${services[*]}"
if ! "${compose[@]}" up --detach --no-build "${services[@]}" >"$work/up.log" 2>&1; then
    cat "$work/up.log" >&2
    exit 1
fi
phase up

# 4. health
container() { podman ps --all --quiet --filter "label=io.podman.compose.project=$project" \
    --filter "label=com.docker.compose.service=$1"; }
logs() { podman logs --tail 30 "$(container "$1")" >&2 2>&1 || true; }
init_exit=$(podman wait "$(container fleet-init)")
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
        until podman healthcheck run "$id" >/dev/null 2>&1; do
            if [ "$(podman inspect --format '{{.State.Running}}' "$id")" != true ] ||
                [ $SECONDS -ge $deadline ]; then
                podman logs --tail 30 "$id" >&2 2>&1 || true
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
podman exec "$(container fleet)" cat /var/lib/fcooper/fleet/reports/latest.json >"$work/report.json"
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
        podman exec "$1" python3 -c "import sys, urllib.request as u; \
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
