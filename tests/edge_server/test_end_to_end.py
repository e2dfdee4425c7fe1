"""End to end: ``edge-server serve`` (uvicorn, the shipped lite weights) on 127.0.0.1, two
vehicles of a simulated scene uploading signed frames over real HTTP.

The scene is the one of tests/fcooper/test_edge.py: cars that only the neighbour's LiDAR hit
are found by VFF and SFF with the neighbour, and not without it.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from prometheus_client.parser import text_string_to_metric_families

from fcooper.codec import WireFrame, encode
from fcooper.frames import Frame
from fcooper.geometry import bev_iou
from fcooper.model.weights import SHIPPED_WEIGHTS, LoadedWeights, load_detector
from fcooper.signing import HEADERS, generate_keys, load_private_key, sign_frame, upload_headers
from fcooper.vehicle import extract

from ..conftest import EdgeStarter, neighbour_only_cars

pytestmark = pytest.mark.slow

SLOT_WAIT = 2.0


@dataclass
class Scene:
    loaded: LoadedWeights
    frames: dict[str, Frame]
    hidden: np.ndarray  # (K, 7) cars only car1 saw, car0's LiDAR frame
    keys: dict[str, Ed25519PrivateKey]
    seqs: dict[str, Iterator[int]]

    def upload(self, client: httpx.Client, vid: str, kind: str, t: float) -> httpx.Response:
        frame = self.frames[vid]
        seq = next(self.seqs[vid])
        payload = extract(self.loaded.detector, frame.points, kind).payload
        pose = tuple(float(v) for v in frame.pose)
        wire = WireFrame(vid, seq, t, pose, self.loaded.model_id, payload)  # type: ignore[arg-type]
        body = encode(wire)
        headers = upload_headers(self.keys[vid], vid, seq, t, body)
        return client.post("/v1/frames", content=body, headers=headers)

    def found(self, answer: dict[str, Any]) -> int:
        """Hidden cars the answer's boxes (score >= 0.5) match at BEV IoU >= 0.5."""
        boxes = np.array(answer["boxes"]).reshape(-1, 7)[np.array(answer["scores"]) >= 0.5]
        return int((bev_iou(self.hidden, boxes).max(axis=1, initial=0) >= 0.5).sum())


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Scene:
    loaded = load_detector(SHIPPED_WEIGHTS)
    frames, hidden = neighbour_only_cars()
    root = tmp_path_factory.mktemp("e2e-keys")
    keys = {}
    for vid in frames:
        pair = generate_keys(root / "private" / vid)
        keys[vid] = load_private_key(pair.private)
        (root / "enrolled").mkdir(exist_ok=True)
        (root / "enrolled" / f"{vid}.pub").write_bytes(pair.public.read_bytes())
    seqs = {vid: itertools.count() for vid in frames}
    return Scene(loaded, frames, hidden, keys, seqs)


@pytest.fixture(scope="module")
def server(
    scene: Scene, tmp_path_factory: pytest.TempPathFactory, serve_edge: EdgeStarter
) -> Iterator[str]:
    """``edge-server serve`` on a free port of 127.0.0.1; its base URL."""
    keys_dir = next(iter(tmp_path_factory.getbasetemp().glob("e2e-keys*"))) / "enrolled"
    with serve_edge(keys_dir, "--slot-wait", str(SLOT_WAIT)) as (url, _):
        yield url


@pytest.fixture
def client(server: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server, timeout=30) as c:
        yield c


@pytest.mark.parametrize(("kind", "t"), [("voxel", 0.0), ("spatial", 10.0)])
def test_the_neighbour_brings_in_the_car_only_it_saw(
    scene: Scene, client: httpx.Client, kind: str, t: float
) -> None:
    alone = scene.upload(client, "car0", kind, t)
    assert alone.status_code == 200, alone.text
    assert alone.json()["fused"] == [] and scene.found(alone.json()) == 0
    neighbour = scene.upload(client, "car1", kind, t)
    assert neighbour.json()["fused"] == ["car0"]
    # car1 came after car0's answer: car0's latest detections are re-fused with it.
    for _ in range(100):
        latest = client.get("/v1/vehicles/car0/detections").json()
        if latest["revision"] >= 1:
            break
        time.sleep(0.05)
    assert latest["fused"] == ["car1"] and scene.found(latest) >= 1
    together = scene.upload(client, "car0", kind, t)
    assert together.json()["fused"] == ["car1"] and scene.found(together.json()) >= 1
    assert together.json()["mode"] == {"voxel": "vff", "spatial": "sff"}[kind]


@pytest.mark.parametrize(("kind", "mode", "t"), [("points", "raw", 20.0), ("boxes", "late", 30.0)])
def test_raw_and_late_fusion(
    scene: Scene, client: httpx.Client, kind: str, mode: str, t: float
) -> None:
    scene.upload(client, "car1", kind, t)
    answer = scene.upload(client, "car0", kind, t)
    assert answer.status_code == 200, answer.text
    assert answer.json()["mode"] == mode and answer.json()["fused"] == ["car1"]
    assert scene.found(answer.json()) >= (1 if kind == "points" else 0)


def test_a_receiver_uploading_first_gets_its_slots_neighbour(
    scene: Scene, client: httpx.Client
) -> None:
    for vid in ("car0", "car1"):  # the slot before: both are known, with voxel frames
        scene.upload(client, vid, "voxel", 39.0)
    with ThreadPoolExecutor(2) as pool:
        first = pool.submit(scene.upload, client, "car0", "voxel", 40.0)
        time.sleep(0.5)
        second = pool.submit(scene.upload, client, "car1", "voxel", 40.0)
        answer, other = first.result().json(), second.result().json()
    assert answer["fused"] == ["car1"] and other["fused"] == ["car0"]
    # Woken by car1's arrival (0.5 s after car0's request began), not by the deadline.
    assert 100 <= answer["times_ms"]["slot_wait"] < SLOT_WAIT * 1e3 / 2
    assert scene.found(answer) >= 1


def test_health_info_and_metrics_over_http(scene: Scene, client: httpx.Client) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json()["model"] == scene.loaded.model_id
    assert client.get("/v1/info").json()["model"]["preset"] == "lite"
    families = {f.name: f for f in text_string_to_metric_families(client.get("/metrics").text)}
    frames = {
        s.labels["mode"]: s.value
        for s in families["fcooper_frames"].samples
        if s.name == "fcooper_frames_total"
    }
    assert frames.get("vff", 0) >= 1 and "fcooper_stage_seconds" in families
    assert client.get("/docs").status_code == 200


def test_an_unenrolled_sender_is_refused(
    scene: Scene, client: httpx.Client, tmp_path: Path
) -> None:
    stranger = load_private_key(generate_keys(tmp_path / "car9").private)
    body = b"\x28\xb5\x2f\xfd" + bytes(16)
    signature = sign_frame(stranger, "car9", 0, 0.0, body)
    headers = {
        "Content-Encoding": "zstd",
        HEADERS.vehicle: "car9",
        HEADERS.seq: "0",
        HEADERS.time: "0.0",
        HEADERS.signature: signature,
    }
    refused = client.post("/v1/frames", content=body, headers=headers)
    # The answer of a forgery, word for word: answers do not tell which ids are enrolled.
    # (car0's seq and time far ahead of its others, so that it is the signature that fails)
    ahead = {HEADERS.vehicle: "car0", HEADERS.seq: str(10**12), HEADERS.time: "1e12"}
    forged = client.post("/v1/frames", content=body, headers=headers | ahead)
    assert refused.status_code == forged.status_code == 403
    assert refused.json()["error"] == forged.json()["error"] == "forged"
    assert refused.json()["detail"].replace("car9", "car0") == forged.json()["detail"]
