#!/usr/bin/env bash
# fleet-init (one-shot, before the edge and the fleet start): on the first start, simulate the
# fleet's scene and make one Ed25519 key pair per car into the fleet's volume, and enrol each
# public key in the edge's volume. Idempotent: what exists is kept, so keys survive restarts;
# `docker compose down -v` forgets them. Nothing here is ever baked into an image or committed.
set -euo pipefail

fleet="${FCOOPER_FLEET_DIR:-/var/lib/fcooper/fleet}"
edge_keys="${FCOOPER_EDGE_KEYS_DIR:-/var/lib/fcooper/edge-keys}"
scene="$fleet/scene"
keys="$fleet/keys"

if [ ! -s "$scene/scene.json" ]; then
    # A few seconds on 2 cores: 3 VLP-16 cars x 5 captures.
    echo "fleet-init: simulating the fleet's scene into $scene"
    fcooper simulate --out "$scene" --overwrite \
        --scenario "${FCOOPER_FLEET_SCENARIO:-multi-lane}" \
        --vehicles "${FCOOPER_FLEET_VEHICLES:-3}" \
        --frames "${FCOOPER_FLEET_FRAMES:-5}" \
        --lidar "${FCOOPER_FLEET_LIDAR:-vlp16}" \
        --seed "${FCOOPER_FLEET_SEED:-20000}"
fi

mkdir -p "$keys"
chmod 0700 "$keys"
for car in "$scene"/*/; do
    vehicle=$(basename "$car")
    [ "$vehicle" = labels ] && continue
    if [ ! -s "$keys/$vehicle.key" ]; then
        vehicle-client keygen "$vehicle" --out "$keys" >/dev/null
        echo "fleet-init: made the key pair of $vehicle"
    fi
    edge-server enroll "$vehicle" "$keys/$vehicle.key.pub" --keys-dir "$edge_keys" >/dev/null
    echo "fleet-init: enrolled $vehicle at the edge"
done
