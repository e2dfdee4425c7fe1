"""The dashboard in a real browser: ``edge-server serve`` (uvicorn, the shipped lite weights) on
127.0.0.1, three vehicles of a simulated scene uploading signed frames over HTTP, and the
system's chromium, headless, driven by playwright, loading ``/dashboard``.

car0 and car1 send VFF and fuse each other; car2 sends SFF, which a VFF receiver cannot take
(skipped: ``kind``), so it is answered alone: every panel has something to show. The
screenshot is written under the test's tmp_path and its path printed (``-rA`` or ``-s``) and
recorded as the test's ``screenshot`` property (``--junitxml``).

Needs chromium (Debian: ``apt-get install -y --no-install-recommends chromium``) and the
``playwright`` package; playwright's own browser download is not used (no internet).
"""

from __future__ import annotations

import itertools
import os
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from fcooper.codec import WireFrame, encode
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.signing import generate_keys, load_private_key, upload_headers
from fcooper.sim import SimConfig, simulate_frames
from fcooper.vehicle import extract

from ..conftest import EdgeStarter

pytestmark = pytest.mark.slow

KINDS = {"car0": "voxel", "car1": "voxel", "car2": "spatial"}
SLOT_S = 0.5  # the fleet's capture period
SLOT_WAIT = 1.0


def _chromium() -> str | None:
    for candidate in (
        os.environ.get("FCOOPER_CHROMIUM"),
        shutil.which("chromium"),
        shutil.which("chromium-browser"),
        "/usr/bin/chromium",
    ):
        if candidate and Path(candidate).is_file():
            return candidate
    return None


CHROMIUM = _chromium()
if CHROMIUM is None:
    pytest.skip(
        "no chromium binary (Debian: apt-get install -y --no-install-recommends chromium; "
        "or set FCOOPER_CHROMIUM)",
        allow_module_level=True,
    )
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')"
)


@dataclass
class Fleet:
    """Signed bodies of each vehicle's one frame, sent again slot after slot."""

    model: str
    wires: dict[str, WireFrame]
    keys: dict[str, Ed25519PrivateKey]
    keys_dir: Path

    def upload(self, client: httpx.Client, vid: str, seq: int, t: float) -> httpx.Response:
        w = self.wires[vid]
        body = encode(WireFrame(vid, seq, t, w.pose, w.model, w.payload))
        headers = upload_headers(self.keys[vid], vid, seq, t, body)
        return client.post("/v1/frames", content=body, headers=headers)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Fleet:
    loaded = load_detector(SHIPPED_WEIGHTS)
    config = SimConfig(scenario="multi-lane", vehicles=3, frames=1, lidar="vlp16", seed=20_000)
    _, frames, _ = next(iter(simulate_frames(config)))
    assert sorted(frames) == sorted(KINDS)
    root = tmp_path_factory.mktemp("dashboard-keys")
    (root / "enrolled").mkdir()
    keys, wires = {}, {}
    for vid, frame in frames.items():
        pair = generate_keys(root / "private" / vid)
        keys[vid] = load_private_key(pair.private)
        (root / "enrolled" / f"{vid}.pub").write_bytes(pair.public.read_bytes())
        payload = extract(loaded.detector, frame.points, KINDS[vid]).payload
        pose = tuple(float(v) for v in frame.pose)
        wires[vid] = WireFrame(vid, 0, 0.0, pose, loaded.model_id, payload)  # type: ignore[arg-type]
    return Fleet(loaded.model_id, wires, keys, root / "enrolled")


@pytest.fixture(scope="module")
def server(fleet: Fleet, serve_edge: EdgeStarter) -> Iterator[str]:
    """``edge-server serve`` on a free port of 127.0.0.1; its base URL."""
    with serve_edge(fleet.keys_dir, "--slot-wait", str(SLOT_WAIT)) as (url, _):
        yield url


@pytest.fixture
def uploading(fleet: Fleet, server: str) -> Iterator[list[httpx.Response]]:
    """The fleet uploading one slot every SLOT_S (each car in its own thread, as on the road)
    until the test ends; the answers so far."""
    answers: list[httpx.Response] = []
    stop = threading.Event()

    def drive() -> None:
        with httpx.Client(base_url=server, timeout=30) as client, ThreadPoolExecutor(3) as pool:
            for slot in itertools.count():
                began = time.monotonic()
                t = slot * SLOT_S
                sent = [pool.submit(fleet.upload, client, vid, slot, t) for vid in KINDS]
                answers.extend(f.result() for f in sent)
                if stop.wait(max(0.0, SLOT_S - (time.monotonic() - began))):
                    return

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    try:
        yield answers
    finally:
        stop.set()
        driver.join(60)
    assert not driver.is_alive()


def _number(page: Any, selector: str) -> float:
    value = page.get_attribute(selector, "data-value")
    return float(value) if value else 0.0


def test_the_dashboard_shows_the_fleet_in_a_real_browser(
    server: str,
    uploading: list[httpx.Response],
    tmp_path: Path,
    record_property: Callable[[str, object], None],
) -> None:
    errors: list[str] = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto(f"{server}/dashboard")
            # Enough frames for every panel: fused and alone answers, and each car's boxes.
            page.wait_for_function(
                """() => {
                  const n = (id) => Number(document.getElementById(id).dataset.value || 0);
                  return n("frames") >= 9 && n("fused-frames") > 0 && n("alone-frames") > 0
                    && n("vehicles") === 3 && document.querySelectorAll("#bev .box").length > 0
                    && document.querySelectorAll("#payload .payload-row").length === 3;
                }""",
                timeout=30_000,
            )
            page.wait_for_timeout(1600)  # one more poll: the charts have two windows' worth
            shot = tmp_path / "dashboard.png"
            page.screenshot(path=str(shot), full_page=True)
            record_property("screenshot", str(shot))
            print(f"dashboard screenshot: {shot}")
            figures = {
                name: _number(page, f"#{name}")
                for name in (
                    "vehicles",
                    "fps",
                    "p50",
                    "p95",
                    "bytes",
                    "frames",
                    "fused-frames",
                    "alone-frames",
                    "boxes-fused",
                    "neighbours-fused",
                    "neighbours-skipped",
                )
            }
            stages = page.eval_on_selector_all(
                "#stage-table tr.stage",
                "rows => Object.fromEntries(rows.map(r => [r.dataset.stage, "
                "Number(r.querySelector('.p50').dataset.value || 0)]))",
            )
            payload = page.eval_on_selector_all(
                "#payload .payload-row",
                "rows => rows.map(r => [r.dataset.vehicle, r.dataset.kind, "
                "Number(r.dataset.value)])",
            )
            series = page.locator("#latency polyline.series").count()
            boxes = page.locator("#bev .box").count()
            poses = page.locator("#bev .pose").count()
            status = page.get_attribute("#status", "class")
        finally:
            browser.close()
    assert shot.stat().st_size > 10_000
    # 503: the edge shed a frame under load (Retry-After), which a busy 2-core CI may see.
    codes = [r.status_code for r in uploading]
    assert set(codes) <= {200, 503} and codes.count(200) >= 9, [r.text for r in uploading[:3]]
    assert figures["vehicles"] == 3 and all(v > 0 for v in figures.values()), figures
    assert {"decode", "fuse", "rpn", "nms", "total"} <= set(stages)
    assert stages["total"] > 0 and stages["rpn"] > 0, stages
    assert sorted((vid, kind) for vid, kind, _ in payload) == sorted(KINDS.items())
    assert all(size > 1000 for *_, size in payload), payload  # bytes per frame
    assert series >= len(stages) and boxes > 0 and poses == 3
    assert status == "live" and not errors, errors


def test_the_api_docs_render_with_no_internet(server: str) -> None:
    """``/docs`` in the browser with every request off the edge's host refused: Swagger UI
    comes from the edge itself and shows the API."""
    elsewhere: list[str] = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        try:
            page = browser.new_page()

            def route(r: Any) -> None:
                if r.request.url.startswith(server):
                    r.continue_()
                else:
                    elsewhere.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.goto(f"{server}/docs")
            page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
            title = page.inner_text(".swagger-ui .info .title")
            operations = page.locator(".opblock-summary-path").all_inner_texts()
        finally:
            browser.close()
    assert "F-Cooper edge" in title and not elsewhere, elsewhere
    assert "/v1/frames" in operations and "/v1/info" in operations
