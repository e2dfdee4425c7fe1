"""The edge under attack, against a real ``edge-server serve`` (uvicorn) on 127.0.0.1: each test
reproduces an attack an outsider (no key) or an on-path listener can make, then checks that
legitimate vehicles are still served and nothing of theirs is lost (docs/edge.md, threat
model)."""

from __future__ import annotations

import json
import shutil
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import numpy as np
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from fcooper.codec import BoxesPayload, VoxelPayload, WireFrame, encode
from fcooper.lab.channels import feature_bounds
from fcooper.lab.fuzz import mutate
from fcooper.model.weights import load_detector, manifest_path, update_manifest
from fcooper.signing import HEADERS, upload_headers

from ..conftest import EdgeStarter, tiny_cloud
from .conftest import Fleet

pytestmark = pytest.mark.slow

# Short deadlines, so that the tests see them expire: a body has 1 s plus its size at 10 MB/s,
# headers 1 s.
# Signed frames damaged at random in the suite (benchmarks/fuzz.py runs 10,000+).
FUZZ_FRAMES = 200
DEADLINES = ("--body-timeout", "1", "--min-body-rate", "10000000", "--header-timeout", "1")


@pytest.fixture(scope="module")
def edge_url(
    serve_edge: EdgeStarter, tiny_weights: Path, keys: tuple[Path, dict[str, Ed25519PrivateKey]]
) -> Iterator[tuple[str, list[str]]]:
    options = ("--weights", str(tiny_weights), "--fusion", "receiver", *DEADLINES)
    with serve_edge(keys[0], *options) as (url, log):
        yield url, log


@pytest.fixture
def client(edge_url: tuple[str, list[str]]) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=edge_url[0], timeout=30) as c:
        yield c


_SEQ = iter(range(1, 10**9))


def _post(client: httpx.Client, fleet: Fleet, vid: str = "car0", **kw: Any) -> httpx.Response:
    """A fresh valid frame of ``vid`` (seq and time moving on across the module)."""
    seq = next(_SEQ)
    return client.post("/v1/frames", **fleet.upload(vid, seq, float(seq), **kw))


def _connect(url: str) -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=10)
    return sock


def _half_open(url: str, vid: str = "car0", length: int = 8_000_000) -> socket.socket:
    """Headers of an upload announcing ``length`` bytes, then nothing: no key needed."""
    sock = _connect(url)
    head = (
        f"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nContent-Encoding: zstd\r\n"
        f"Content-Length: {length}\r\n{HEADERS.vehicle}: {vid}\r\n"
        f"{HEADERS.seq}: {(1 << 63) - 1}\r\n{HEADERS.time}: 1e308\r\n"
        f"{HEADERS.signature}: {'A' * 86}==\r\n\r\n"
    )
    sock.sendall(head.encode())
    return sock


def _closed_within(sock: socket.socket, seconds: float) -> tuple[bool, bytes]:
    """Whether the server closed ``sock`` within ``seconds``, and what it sent before."""
    sock.settimeout(seconds)
    got = b""
    try:
        while chunk := sock.recv(65536):
            got += chunk
    except TimeoutError:
        return False, got
    except ConnectionResetError:
        pass
    return True, got


def test_half_open_uploads_without_a_key_stop_nobody(
    edge_url: tuple[str, list[str]], client: httpx.Client, fleet: Fleet
) -> None:
    url, _ = edge_url
    attackers = [_half_open(url, f"car{k % 4}") for k in range(50)]
    try:
        answers = [_post(client, fleet, vid) for vid in ("car0", "car1", "car2", "car0")]
        assert [a.status_code for a in answers] == [200] * 4, [a.text for a in answers]
        # Each stalled body is cut at its deadline (1 s + 8 MB at 10 MB/s) with a 408.
        closed, got = _closed_within(attackers[0], 10.0)
        assert closed and b" 408 " in got.split(b"\r\n")[0] and b"body_timeout" in got
    finally:
        for sock in attackers:
            sock.close()
    # The seq and time the attackers claimed were never recorded: car0 goes on as before.
    assert _post(client, fleet, "car0").status_code == 200


def test_headers_sent_slowly_or_endlessly_are_cut_off(
    edge_url: tuple[str, list[str]], client: httpx.Client, fleet: Fleet
) -> None:
    url, _ = edge_url
    slow = [_connect(url) for _ in range(50)]
    for sock in slow:
        sock.sendall(b"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nX-Slow: a")  # never ends
    endless = _connect(url)
    endless.sendall(b"GET /healthz HTTP/1.1\r\nHost: edge\r\nX-Big: " + b"a" * 100_000)
    long_url = _connect(url)
    long_url.sendall(b"GET /" + b"a" * 100_000)  # a request line that never ends
    try:
        assert _post(client, fleet).status_code == 200
        for sock in (endless, long_url):
            closed, got = _closed_within(sock, 5.0)  # past header_bytes: refused at once
            assert closed and got.startswith(b"HTTP/1.1 4")
        start = time.perf_counter()
        closed, _ = _closed_within(slow[0], 5.0)  # the header deadline (1 s) closes them
        assert closed and time.perf_counter() - start < 5.0
        assert all(_closed_within(sock, 2.0)[0] for sock in slow[1:])
        assert client.get("/healthz").status_code == 200
    finally:
        for sock in (*slow, endless, long_url):
            sock.close()


@pytest.mark.parametrize(
    "request_bytes",
    [
        b"GET /healthz HTTP/1.1\r\nHost: edge\r\nX-Bad\xff: \xfe\r\n\r\n",  # non-ASCII name
        b"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nContent-Length: -3\r\n\r\n",
        b"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n",
        b"GET /healthz HTTP/1.1\r\nHost: edge\r\nX-Big: " + b"a" * 100_000,  # past header_bytes
    ],
    ids=["header-bytes", "content-length", "chunking", "endless-header"],
)
def test_requests_h11_cannot_parse_get_the_json_error(
    edge_url: tuple[str, list[str]], client: httpx.Client, request_bytes: bytes
) -> None:
    sock = _connect(edge_url[0])
    try:
        sock.sendall(request_bytes)
        closed, got = _closed_within(sock, 5.0)
    finally:
        sock.close()
    head, _, body = got.partition(b"\r\n\r\n")
    assert closed and head.startswith(b"HTTP/1.1 400 "), got[:300]
    assert b"content-type: application/json" in head.lower()
    assert json.loads(body)["error"] == "bad_request"
    assert client.get("/healthz").status_code == 200


def test_past_max_connections_the_answer_is_json_with_retry_after(
    serve_edge: EdgeStarter, tiny_weights: Path, keys: tuple[Path, dict[str, Ed25519PrivateKey]]
) -> None:
    options = ("--weights", str(tiny_weights), "--max-connections", "3")
    with serve_edge(keys[0], *options) as (url, _):
        idle = [_connect(url) for _ in range(3)]
        try:
            with httpx.Client(base_url=url, timeout=10) as c:
                refused = c.get("/healthz")
        finally:
            for sock in idle:
                sock.close()
        assert refused.status_code == 503 and refused.headers["retry-after"] == "1"
        assert refused.json()["error"] == "saturated" and "--max-connections" in refused.text


@pytest.fixture(scope="module")
def bounded_weights(tiny_weights: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny weights with the feature bounds of their own clouds in the manifest (as
    ``fcooper feature-bounds`` records them for shipped weights)."""
    path = tmp_path_factory.mktemp("bounded") / "tiny.pt"
    shutil.copyfile(tiny_weights, path)
    shutil.copyfile(manifest_path(tiny_weights), manifest_path(path))
    loaded = load_detector(path)
    clouds = [SimpleNamespace(points=tiny_cloud(seed)) for seed in range(4)]
    update_manifest(path, {"feature_bounds": feature_bounds(loaded.detector, clouds)})
    return path


def test_an_enrolled_car_cannot_poison_or_teleport(
    serve_edge: EdgeStarter, bounded_weights: Path, keys: tuple[Path, dict[str, Any]], fleet: Fleet
) -> None:
    """Signed lies (paper §6): a voxel table of 65504s under a neighbour's pose, a jump of
    5 km in a second. Each is refused 400 ``implausible`` before it is stored, so the honest
    car's answer is what it was without them."""
    options = ("--weights", str(bounded_weights), "--fusion", "receiver", "--slot-wait", "0")
    with serve_edge(keys[0], *options) as (url, _), httpx.Client(base_url=url, timeout=30) as c:
        honest = c.post("/v1/frames", **fleet.upload("car1", 1, 1.0, x=5.0))
        assert honest.status_code == 200, honest.text
        first = c.post("/v1/frames", **fleet.upload("car0", 1, 1.0))
        assert first.json()["fused"] == ["car1"]
        real = fleet.frame("car1", 2, 1.0, x=5.0).payload
        assert isinstance(real, VoxelPayload)
        poison = VoxelPayload(real.coords, np.full_like(real.features, 65504.0), real.grid)
        frame = WireFrame("car1", 2, 1.0, (5.0, 0, 1.7, 0, 0, 0), fleet.loaded.model_id, poison)
        body = encode(frame)
        refused = c.post("/v1/frames", content=body, headers=fleet.headers("car1", 2, 1.0, body))
        assert refused.status_code == 400 and refused.json()["error"] == "implausible"
        assert refused.json()["field"] == "feats", refused.text
        jump = WireFrame("car1", 3, 2.0, (5005.0, 0, 1.7, 0, 0, 0), fleet.loaded.model_id, real)
        body = encode(jump)
        refused = c.post("/v1/frames", content=body, headers=fleet.headers("car1", 3, 2.0, body))
        assert refused.status_code == 400 and refused.json()["field"] == "pose", refused.text
        assert "at most 80 m" in refused.json()["detail"]
        again = c.post("/v1/frames", **fleet.upload("car0", 2, 1.0))
        assert again.json()["boxes"] == first.json()["boxes"]  # nothing of the lies was fused
        metrics = c.get("/metrics").text
        for field in ("feats", "pose"):
            assert (
                f'fcooper_rejections_total{{field="{field}",reason="implausible"}} 1.0' in metrics
            )


def test_a_late_frame_of_2000_boxes_is_refused_at_once(client: httpx.Client, fleet: Fleet) -> None:
    """Late fusion's NMS is quadratic in boxes: a frame holds at most the detector's
    ``max_detections`` (the tiny preset's 100), refused before any fusion."""
    rng = np.random.default_rng(0)
    boxes = np.column_stack(
        [
            rng.uniform(-14, 14, (2000, 2)),
            np.full((2000, 1), -1.0),
            np.tile([4.0, 1.8, 1.5], (2000, 1)),
            rng.uniform(-3, 3, (2000, 1)),
        ]
    ).astype(np.float32)
    seq = next(_SEQ)
    payload = BoxesPayload(boxes, rng.uniform(0.5, 1, 2000).astype(np.float32))
    frame = WireFrame("car1", seq, float(seq), (0.0,) * 6, fleet.loaded.model_id, payload)
    body = encode(frame)
    start = time.perf_counter()
    refused = client.post(
        "/v1/frames", content=body, headers=fleet.headers("car1", seq, float(seq), body)
    )
    assert time.perf_counter() - start < 2.0
    assert refused.status_code == 400 and refused.json()["field"] == "boxes", refused.text
    # Not taken, so its seq is not spent: the vehicle's next frame goes through.
    assert _post(client, fleet, "car1").status_code == 200
    # A phantom: one box 3e38 m long (a poisoned late frame) is refused the same way.
    seq = next(_SEQ)
    phantom = boxes[:1].copy()
    phantom[0, 3:6] = 3e38
    frame = WireFrame("car1", seq, float(seq), (0.0,) * 6, fleet.loaded.model_id,
                      BoxesPayload(phantom, np.ones(1, np.float32)))  # fmt: skip
    body = encode(frame)
    headers = fleet.headers("car1", seq, float(seq), body)
    poisoned = client.post("/v1/frames", content=body, headers=headers)
    assert poisoned.status_code == 400 and "sizes" in poisoned.json()["detail"], poisoned.text


def test_a_listener_cannot_spend_a_vehicles_seq(client: httpx.Client, fleet: Fleet) -> None:
    """A captured frame re-sent under another Content-Encoding is a forgery (the encoding is
    signed), and a frame that fails to decode does not use up its seq."""
    seq = next(_SEQ)
    body = fleet.body("car2", seq, float(seq))
    headers = fleet.headers("car2", seq, float(seq), body)
    swapped = client.post(
        "/v1/frames", content=body, headers=headers | {"Content-Encoding": "gzip"}
    )
    assert swapped.status_code == 403 and swapped.json()["error"] == "forged"
    genuine = client.post("/v1/frames", content=body, headers=headers)
    assert genuine.status_code == 200, genuine.text
    # The vehicle's own frame whose headers disagree with it: refused, and the seq stays free.
    seq = next(_SEQ)
    body = fleet.body("car2", seq, float(seq))
    wrong = upload_headers(fleet.private["car2"], "car2", seq, float(seq) + 0.5, body)
    assert client.post("/v1/frames", content=body, headers=wrong).status_code == 400
    right = client.post(
        "/v1/frames", content=body, headers=fleet.headers("car2", seq, float(seq), body)
    )
    assert right.status_code == 200, right.text


def test_a_seq_past_the_wire_locks_nobody_out(client: httpx.Client, fleet: Fleet) -> None:
    seq = 1 << 63
    body = fleet.body("car3", 1, 1.0)
    headers = fleet.headers("car3", 1, 1.0, body) | {HEADERS.seq: str(seq)}
    refused = client.post("/v1/frames", content=body, headers=headers)
    assert refused.status_code == 400 and refused.json()["field"] == HEADERS.seq
    assert _post(client, fleet, "car3").status_code == 200


def test_a_client_gone_mid_body_is_not_an_internal_error(
    edge_url: tuple[str, list[str]], client: httpx.Client, fleet: Fleet
) -> None:
    url, log = edge_url
    seq = next(_SEQ)
    body = fleet.body("car0", seq, float(seq))
    headers = fleet.headers("car0", seq, float(seq), body)
    sock = _connect(url)
    head = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
    request = f"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nContent-Length: {len(body)}\r\n"
    sock.sendall(f"{request}{head}\r\n".encode() + body[: len(body) // 2])
    sock.close()
    time.sleep(0.5)
    metrics = client.get("/metrics").text
    assert 'fcooper_rejections_total{field="body",reason="disconnected"}' in metrics
    assert 'reason="internal"' not in metrics
    assert not any("Traceback" in line or "unexpected" in line for line in log)
    # The frame was never taken: sent again in full, it is.
    assert client.post("/v1/frames", content=body, headers=headers).status_code == 200


def test_a_frame_taken_before_a_restart_is_refused_after_it(
    serve_edge: EdgeStarter,
    tiny_weights: Path,
    keys: tuple[Path, dict[str, Ed25519PrivateKey]],
    fleet: Fleet,
    tmp_path: Path,
) -> None:
    options = ("--weights", str(tiny_weights), "--replay-file", str(tmp_path / "replay.json"))
    body = fleet.body("car0", 7, 7.0)
    headers = fleet.headers("car0", 7, 7.0, body)
    with serve_edge(keys[0], *options) as (url, _):
        taken = httpx.post(f"{url}/v1/frames", content=body, headers=headers, timeout=30)
        assert taken.status_code == 200, taken.text
    with serve_edge(keys[0], *options) as (url, _):  # restarted: a listener replays the frame
        again = httpx.post(f"{url}/v1/frames", content=body, headers=headers, timeout=30)
        assert again.status_code == 409 and again.json()["error"] == "replay", again.text


def test_mutated_signed_frames_get_4xx_never_5xx(client: httpx.Client, fleet: Fleet) -> None:
    """A fuzz of signed frames (each damaged, then signed, so that it passes the signature and
    reaches the decoder and the fusion): answers are 200 or 4xx with JSON, never 5xx, and a
    valid frame is served after them."""
    rng = np.random.default_rng(2026)
    kinds = ("voxel", "voxel", "points", "boxes")
    statuses: dict[int, int] = {}
    for k in range(FUZZ_FRAMES):
        seq = next(_SEQ)
        body = mutate(fleet.body("car1", seq, float(seq), kind=kinds[k % 4]), rng)
        headers = fleet.headers("car1", seq, float(seq), body)
        response = client.post("/v1/frames", content=body, headers=headers)
        statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
        assert response.status_code < 500, response.text
        assert "error" in response.json() or response.status_code == 200
    assert sum(v for s, v in statuses.items() if 400 <= s < 500) > FUZZ_FRAMES // 2, statuses
    assert _post(client, fleet, "car1").status_code == 200
