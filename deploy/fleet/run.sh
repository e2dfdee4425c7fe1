#!/usr/bin/env bash
# fleet: replay the scene of fleet-init through the emulated radio link (the `link` service, a
# `netem proxy` in front of the edge) with vehicle-client, again and again. Each replay writes
# its report to $FCOOPER_FLEET_DIR/reports/latest.json, which the healthcheck reads.
set -euo pipefail

fleet="${FCOOPER_FLEET_DIR:-/var/lib/fcooper/fleet}"
server="${FCOOPER_FLEET_SERVER:-http://link:9000}"
runs="${FCOOPER_FLEET_RUNS:-0}"      # 0: forever
pause="${FCOOPER_FLEET_PAUSE_S:-2}"
reports="$fleet/reports"
mkdir -p "$reports"

# As PID 1, bash ignores SIGTERM unless it traps it: forward it to the replay (which records its
# frames as interrupted) and leave, so `compose down` takes a second, not its timeout. Children
# run in the background and are waited for, as bash runs traps only between commands.
child=
stop() {
    [ -n "$child" ] && kill -TERM "$child" 2>/dev/null && wait "$child"
    exit 143
}
trap stop TERM INT
pause() {
    sleep "$1" &
    child=$!
    wait "$child"
}

# The edge may still be loading its model: wait for /readyz through the link.
until python3 -c "import sys, urllib.request; urllib.request.urlopen(sys.argv[1] + '/readyz', timeout=5)" \
    "$server" 2>/dev/null; do
    echo "fleet: waiting for the edge at $server"
    pause 2
done

run=0
while [ "$runs" -eq 0 ] || [ "$run" -lt "$runs" ]; do
    run=$((run + 1))
    rc=0
    # --link ideal: the link service already shapes every byte; shaping twice would double it.
    vehicle-client --frames "$fleet/scene" --server "$server" --keys-dir "$fleet/keys" \
        --mode "${FCOOPER_FLEET_MODE:-vff}" --link ideal --no-live \
        --report "$reports/run.json" &
    child=$!
    wait "$child" || rc=$?
    # 0: every capture answered; 3: some skipped or dropped (a busy edge): both are a replay.
    if [ "$rc" -eq 0 ] || [ "$rc" -eq 3 ]; then
        mv "$reports/run.json" "$reports/latest.json"
        echo "fleet: replay $run done (exit $rc)"
    else
        echo "fleet: replay $run failed (exit $rc); again in 5 s" >&2
        pause 5
    fi
    pause "$pause"
done
