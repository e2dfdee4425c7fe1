"""The wire's vocabularies (docs/formats.md, "Wire format v1"), in one module that imports
nothing heavy: the codec uses them to decode, and ``edge-server`` settings and
``vehicle-client`` options check against them before torch loads (a bad option is answered at
once)."""

from __future__ import annotations

__all__ = ["COMPRESSIONS", "DTYPES", "KINDS"]

#: What a frame carries: VFF voxels, SFF cells, raw points, late boxes.
KINDS: tuple[str, ...] = ("voxel", "spatial", "points", "boxes")
#: The body's ``Content-Encoding``.
COMPRESSIONS: tuple[str, ...] = ("zstd", "gzip")
#: Feature encodings: little-endian float32, float16, or uint8 with a float32 step per channel.
DTYPES: tuple[str, ...] = ("f32", "f16", "u8")
