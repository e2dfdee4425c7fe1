"""A real ``edge-server serve`` (the shipped lite weights) on a free port of 127.0.0.1, with two
enrolled vehicles of a simulated scene that upload signed VFF frames over HTTP, as in
tests/edge_server/test_end_to_end.py."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from fcooper.codec import Payload, WireFrame, encode
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.signing import generate_keys, load_private_key, upload_headers
from fcooper.sim import SimConfig, simulate_frames
from fcooper.vehicle import extract

from ..conftest import EdgeStarter

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Edge:
    """A running edge and what its vehicles send."""

    url: str
    model_id: str
    payloads: dict[str, tuple[tuple[float, ...], Payload]]  # vehicle -> (pose, VFF payload)
    keys: dict[str, Ed25519PrivateKey]
    log: list[str]
    seqs: Iterator[int] = field(default_factory=itertools.count)
    t: Iterator[float] = field(default_factory=lambda: itertools.count(1.0))

    def upload_round(self) -> list[dict[str, object]]:
        """Every vehicle uploads its frame for one new capture time; the edge's answers."""
        t = float(next(self.t))
        answers = []
        with httpx.Client(base_url=self.url, timeout=30) as client:
            for vid, (pose, payload) in self.payloads.items():
                seq = next(self.seqs)
                body = encode(WireFrame(vid, seq, t, pose, self.model_id, payload))
                headers = upload_headers(self.keys[vid], vid, seq, t, body)
                answer = client.post("/v1/frames", content=body, headers=headers)
                assert answer.status_code == 200, answer.text
                answers.append(answer.json())
        return answers

    def metrics(self) -> str:
        return httpx.get(f"{self.url}/metrics", timeout=10).text


@pytest.fixture(scope="session")
def edge(tmp_path_factory: pytest.TempPathFactory, serve_edge: EdgeStarter) -> Iterator[Edge]:
    loaded = load_detector(SHIPPED_WEIGHTS)
    config = SimConfig(scenario="multi-lane", vehicles=2, frames=1, lidar="vlp16", seed=20_000)
    _, frames, _ = next(iter(simulate_frames(config)))
    root = tmp_path_factory.mktemp("deploy-edge")
    (root / "enrolled").mkdir()
    keys, payloads = {}, {}
    for vid, frame in sorted(frames.items()):
        pair = generate_keys(root / "private" / vid)
        keys[vid] = load_private_key(pair.private)
        (root / "enrolled" / f"{vid}.pub").write_bytes(pair.public.read_bytes())
        pose = tuple(float(v) for v in frame.pose)
        payloads[vid] = (pose, extract(loaded.detector, frame.points, "voxel").payload)

    with serve_edge(root / "enrolled", "--slot-wait", "0.2") as (url, log):
        yield Edge(url, loaded.model_id, payloads, keys, log)
