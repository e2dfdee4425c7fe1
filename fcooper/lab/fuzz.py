"""Damaged wire frames for the edge's fuzz (``tests/edge_server/test_attacks.py``,
``benchmarks/fuzz.py``): a valid body changed at random, to be signed afterwards, so that it
passes the signature and reaches the decoder, the checks and the fusion."""

from __future__ import annotations

import numpy as np
import zstandard

__all__ = ["mutate"]


def mutate(body: bytes, rng: np.random.Generator) -> bytes:
    """One to three random damages to the zstd ``body``: bits flipped, the rest cut, bytes
    inserted, a run repeated or zeroed; inside the msgpack frame (re-compressed, 70 %) or in
    the compressed stream itself."""
    raw = bytearray(zstandard.ZstdDecompressor().decompress(body))
    target = raw if rng.random() < 0.7 else bytearray(body)
    for _ in range(int(rng.integers(1, 4))):
        at = int(rng.integers(0, max(1, len(target))))
        op = int(rng.integers(0, 5))
        if op == 0 and target:
            target[at] ^= 1 << int(rng.integers(0, 8))
        elif op == 1:
            del target[at:]
        elif op == 2:
            target[at:at] = rng.bytes(int(rng.integers(1, 16)))
        elif op == 3:
            target[at:at] = target[at : at + int(rng.integers(1, 64))] * 3
        else:
            target[at : at + int(rng.integers(1, 32))] = bytes(min(32, len(target) - at))
    if target is raw:
        return zstandard.ZstdCompressor().compress(bytes(raw))
    return bytes(target)
