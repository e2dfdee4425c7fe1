"""deploy/smoke.sh's checks on a running stack (standard library only: any python3 runs it).

    python3 deploy/smoke_checks.py EDGE_URL PROMETHEUS_URL REPORT_JSON [RETRY_SECONDS]
    python3 deploy/smoke_checks.py --replica METRICS_FILE VEHICLES_JSON

- the edge's ``/v1/vehicles`` lists every car of the fleet's report;
- the edge's ``/metrics``: neighbours were fused (``fcooper_neighbours_fused_total`` > 0) and
  frames answered (``fcooper_frames_total``);
- the fleet's report: frames answered with neighbours fused in, detections alone versus fused;
- Prometheus (its HTTP API) holds an ``fcooper_`` series that moved: ``fcooper_frames_total``
  increased over the samples it scraped.

With ``--replica`` (the scale-out stack, one edge replica's ``/metrics`` and ``/v1/vehicles``
as saved by smoke.sh): the replica took frames itself (``fcooper_vehicle_frames_total``),
fused neighbours and sees more than one vehicle (those the other replica took, mirrored).

Prints what it found; exits 1 naming the first check that failed.
"""

from __future__ import annotations

import json
import sys
import time
import urllib.parse
import urllib.request
from typing import Any


def get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=10) as answer:
        return bytes(answer.read())


def metric_sum(text: str, name: str) -> float:
    """Sum of every sample of ``name`` (any labels) in Prometheus text format."""
    total = 0.0
    for line in text.splitlines():
        if line.startswith(name) and line[len(name) : len(name) + 1] in ("{", " "):
            total += float(line.rsplit(" ", 1)[1])
    return total


def prometheus_moved(prometheus: str, query: str) -> tuple[float, float]:
    """First and last value of ``query`` over the last 10 minutes at Prometheus."""
    now = time.time()
    params = {"query": query, "start": now - 600, "end": now, "step": 5}
    answer = json.loads(get(f"{prometheus}/api/v1/query_range?{urllib.parse.urlencode(params)}"))
    series = answer["data"]["result"]
    if not series:
        return 0.0, 0.0
    values = [float(v) for _, v in series[0]["values"]]
    return values[0], values[-1]


def check(edge: str, prometheus: str, report: dict[str, Any]) -> list[str]:
    failures = []
    fleet = sorted(report["summary"]["per_vehicle"])
    listed = sorted(v["vehicle_id"] for v in json.loads(get(f"{edge}/v1/vehicles")))
    print(f"edge /v1/vehicles: {listed} (fleet: {fleet})")
    if not set(fleet) <= set(listed):
        failures.append(f"/v1/vehicles lists {listed}, not every car of the fleet {fleet}")

    metrics = get(f"{edge}/metrics").decode()
    frames = metric_sum(metrics, "fcooper_frames_total")
    fused = metric_sum(metrics, "fcooper_neighbours_fused_total")
    print(f"edge /metrics: fcooper_frames_total {frames:.0f}, neighbours fused {fused:.0f}")
    if frames == 0 or fused == 0:
        failures.append(f"the edge answered {frames:.0f} frames and fused {fused:.0f} neighbours")

    answered = [f for f in report["frames"] if f["status"] == "ok"]
    with_neighbours = [f for f in answered if f.get("fused")]
    print(
        f"fleet report: {len(answered)} of {len(report['frames'])} frames answered, "
        f"{len(with_neighbours)} with neighbours fused"
    )
    for vehicle, found in ((report.get("accuracy") or {}).get("found") or {}).items():
        print(
            f"  {vehicle}: ground-truth cars found alone {found['alone']}, "
            f"fused {found['fused']}, of {found['gt']}"
        )
    ap = (report.get("accuracy") or {}).get("ap") or {}
    if ap:
        print(f"  AP@0.7 all: alone {ap['alone']['all']}, fused {ap.get('fused', {}).get('all')}")
    if not with_neighbours:
        failures.append("no frame of the fleet's report was fused with a neighbour")

    first, last = prometheus_moved(prometheus, "sum(fcooper_frames_total)")
    print(f"prometheus: sum(fcooper_frames_total) went {first:.0f} -> {last:.0f}")
    if not last > first:
        failures.append(f"Prometheus's fcooper_frames_total did not move ({first} -> {last})")
    return failures


def check_replica(metrics: str, vehicles: list[Any]) -> list[str]:
    took = metric_sum(metrics, "fcooper_vehicle_frames_total")
    fused = metric_sum(metrics, "fcooper_neighbours_fused_total")
    print(
        f"smoke: replica took {took:.0f} frames, fused {fused:.0f} neighbours, "
        f"sees {len(vehicles)} vehicles"
    )
    if took > 0 and fused > 0 and len(vehicles) >= 2:
        return []
    return [f"the replica took {took:.0f} frames, fused {fused:.0f}, sees {len(vehicles)}"]


def main() -> None:
    if sys.argv[1:2] == ["--replica"]:
        with open(sys.argv[2]) as m, open(sys.argv[3]) as v:
            failures = check_replica(m.read(), json.load(v))
        for failure in failures:
            print(f"FAILED: {failure}", file=sys.stderr)
        sys.exit(1 if failures else 0)
    edge, prometheus, report_path = sys.argv[1:4]
    with open(report_path) as f:
        report = json.load(f)
    # Between two replays the edge forgets the fleet (its TTL) and Prometheus scrapes every 5 s:
    # look again for a while before failing.
    deadline = time.monotonic() + float(sys.argv[4]) if len(sys.argv) > 4 else 0.0
    while (failures := check(edge.rstrip("/"), prometheus.rstrip("/"), report)) and (
        time.monotonic() < deadline
    ):
        print("... again in 3 s")
        time.sleep(3)
    for failure in failures:
        print(f"FAILED: {failure}", file=sys.stderr)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
