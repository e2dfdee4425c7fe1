"""Shared pieces of the edge tests: an untrained tiny detector saved as weights, enrolled
vehicle keys, signed uploads, and an in-process edge (httpx over ASGI, the lifespan run)."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import torch
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from fastapi import FastAPI

from edge_server.app import create_app
from edge_server.settings import EdgeSettings
from fcooper.codec import Payload, WireFrame, encode
from fcooper.model import Detector, get_preset
from fcooper.model.weights import LoadedWeights, load_detector, save_weights
from fcooper.signing import generate_keys, load_private_key, upload_headers
from fcooper.vehicle import extract

from ..conftest import tiny_cloud

VEHICLES = ("car0", "car1", "car2", "car3")


@pytest.fixture(scope="session")
def tiny_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained tiny detector whose score head is biased up, so that every fusion yields
    boxes (the preset's score threshold is not part of the weights)."""
    torch.manual_seed(0)
    detector = Detector(get_preset("tiny")).eval()
    with torch.no_grad():
        detector.rpn.score.bias.fill_(2.0)
    path = tmp_path_factory.mktemp("weights") / "tiny.pt"
    save_weights(detector, path, {"note": "untrained, for the edge tests"})
    return path


@pytest.fixture(scope="session")
def tiny(tiny_weights: Path) -> LoadedWeights:
    return load_detector(tiny_weights)


@pytest.fixture(scope="session")
def keys(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Ed25519PrivateKey]]:
    """A keys directory with car0..car3 enrolled, and every private key (mallory's too, who is
    not enrolled)."""
    root = tmp_path_factory.mktemp("keys")
    enrolled = root / "enrolled"
    enrolled.mkdir()
    private = {}
    for vid in (*VEHICLES, "mallory"):
        pair = generate_keys(root / "private" / vid)
        private[vid] = load_private_key(pair.private)
        if vid != "mallory":
            (enrolled / f"{vid}.pub").write_bytes(pair.public.read_bytes())
    return enrolled, private


@dataclass
class Fleet:
    """Builds signed uploads of the tiny model for enrolled vehicles."""

    loaded: LoadedWeights
    private: dict[str, Ed25519PrivateKey]
    _payloads: dict[tuple[str, int], Payload] = field(default_factory=dict)

    def payload(self, kind: str = "voxel", seed: int = 0) -> Payload:
        """The tiny detector's ``kind`` payload of :func:`tiny_cloud` ``(seed)`` (computed once)."""
        if (kind, seed) not in self._payloads:
            self._payloads[kind, seed] = extract(
                self.loaded.detector, tiny_cloud(seed), kind
            ).payload
        return self._payloads[kind, seed]

    def frame(
        self,
        vid: str,
        seq: int,
        t: float,
        *,
        kind: str = "voxel",
        x: float = 0.0,
        seed: int = 0,
        model: str | None = None,
    ) -> WireFrame:
        pose = (x, 0.0, 1.7, 0.0, 0.0, 0.0)
        return WireFrame(vid, seq, t, pose, model or self.loaded.model_id, self.payload(kind, seed))

    def body(self, vid: str, seq: int, t: float, **kw: Any) -> bytes:
        return encode(self.frame(vid, seq, t, **kw))

    def headers(
        self,
        vid: str,
        seq: int,
        t: float,
        body: bytes,
        *,
        signer: str | None = None,
        encoding: str = "zstd",
    ) -> dict[str, str]:
        return upload_headers(self.private[signer or vid], vid, seq, t, body, encoding)

    def upload(self, vid: str, seq: int, t: float, **kw: Any) -> dict[str, Any]:
        """``client.post("/v1/frames", **fleet.upload(...))`` arguments for a valid frame."""
        body = self.body(vid, seq, t, **kw)
        return {"content": body, "headers": self.headers(vid, seq, t, body)}


@pytest.fixture(scope="session")
def fleet(tiny: LoadedWeights, keys: tuple[Path, dict[str, Ed25519PrivateKey]]) -> Fleet:
    return Fleet(tiny, keys[1])


@pytest.fixture
def settings(tiny_weights: Path, keys: tuple[Path, dict[str, Ed25519PrivateKey]]) -> EdgeSettings:
    """Signed, the tiny model, no slot wait and no rate limit: tests turn on what they test.

    Per-receiver fusion: most of the edge's tests pin what one receiver's answer holds (who was
    skipped and why, its stage times, its re-fusions); tests/edge_server/test_area.py takes the
    default, area fusion, through the same app."""
    return EdgeSettings(
        weights=tiny_weights,
        keys_dir=keys[0],
        slot_wait=0.0,
        rate_limit_hz=0.0,
        fusion="receiver",
        clock_window=0.0,  # the tests' frames carry scene times (0.0, 1.0, ...), not GPS time
        # the in-process references the tests compare with run in float32 (the tiny model's
        # near-equal scores would order its NMS otherwise in bf16)
        precision="fp32",
    )


@asynccontextmanager
async def running(app: FastAPI) -> AsyncIterator[httpx.AsyncClient]:
    """An httpx client on ``app`` in process, with the app's lifespan run around it."""
    async with app.router.lifespan_context(app):
        # As a server would: a 500 is an answer, not an exception in the client.
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://edge") as client:
            yield client


EdgeFactory = Callable[..., Any]


@pytest.fixture
def edge(settings: EdgeSettings) -> EdgeFactory:
    """``async with edge(slot_wait=0.5) as client:`` an in-process edge with those settings."""

    def make(**overrides: Any) -> Any:
        return running(create_app(EdgeSettings(**{**settings.model_dump(), **overrides})))

    return make
