"""GET /v1/info: what a client negotiates with, and the operator's bounds."""

from __future__ import annotations

import pytest

from fcooper.signing import HEADERS

from ..conftest import EdgeFactory, Fleet

pytestmark = pytest.mark.asyncio


async def test_info_says_what_a_client_needs(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(kinds="voxel,spatial", slot_wait=0.25) as client:
        info = (await client.get("/v1/info")).json()
    cfg = fleet.loaded.detector.config
    assert info["model"]["id"] == fleet.loaded.model_id and info["model"]["preset"] == "tiny"
    assert info["model"]["grid"] == list(cfg.grid.grid_size)
    assert info["model"]["voxel_channels"] == cfg.voxel_channels
    assert info["model"]["precision"] == "fp32"  # as the tests' settings ask
    assert info["kinds"] == ["voxel", "spatial"] and info["compressions"] == ["zstd", "gzip"]
    assert info["limits"]["max_grid_cells"] == cfg.grid.num_voxels
    assert info["limits"]["max_body_bytes"] == info["limits"]["max_compressed_bytes"]
    assert info["memory"]["total"] <= info["memory"]["budget"]
    assert info["store"]["max_vehicles"] == 256 and info["store"]["vehicles"] == 0
    assert info["auth"]["mode"] == "signed" and info["auth"]["warning"] is None
    assert info["auth"]["headers"]["signature"] == HEADERS.signature
    assert info["slots"]["slot_wait_s"] == 0.25


async def test_an_edge_in_bf16_says_so_and_answers(edge: EdgeFactory, fleet: Fleet) -> None:
    # bf16 anywhere (emulated where the CPU lacks it: slower, the same answers)
    async with edge(precision="bf16", fusion="area") as client:
        info = (await client.get("/v1/info")).json()
        response = await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
    assert info["model"]["precision"] == "bf16"
    assert response.status_code == 200 and response.json()["mode"] == "vff"


async def test_docs_and_openapi(edge: EdgeFactory) -> None:
    async with edge() as client:
        docs = await client.get("/docs")
        spec = (await client.get("/openapi.json")).json()
    assert docs.status_code == 200
    post = spec["paths"]["/v1/frames"]["post"]
    assert "application/octet-stream" in post["requestBody"]["content"]
    assert {"400", "401", "403", "409", "413", "415", "429", "503"} <= set(post["responses"])
