"""edge-server: the F-Cooper edge as an async FastAPI service (docs/edge.md, issue 14).

Vehicles upload signed frames (:mod:`fcooper.codec`, :mod:`fcooper.signing`) to
``POST /v1/frames``; the edge keeps each vehicle's latest frame, waits for the neighbours of
the frame's capture slot, fuses with :func:`fcooper.edge.fuse_and_detect` and answers with the
boxes. Modules, outside in:

- ``app`` (``create_app``, the lifespan), ``settings`` (``EdgeSettings``, environment and
  options), ``dependencies`` (the state handlers receive), ``routers`` (one per resource),
  ``schemas`` (the JSON answers), ``errors`` (the error tree and the one HTTP mapping),
  ``cli`` (``edge-server serve | enroll``);
- ``body`` (encoding and the body cap), ``auth`` (keys, signatures, replay), ``ratelimit``
  (per-vehicle token buckets), ``pipeline`` (one upload end to end, re-fusions), ``slots``
  (capture-slot waits), ``area`` (one pass per capture slot), ``inference`` (the bounded
  pool), ``store`` (per-vehicle latest frames), ``shared`` (what several edges share through
  Redis), ``passes`` (one area pass per slot across them), ``plausibility`` (claims no
  honest vehicle makes), ``protocol`` (uvicorn's own refusals as JSON), ``model`` (the
  detector, its codec limits and the memory budget), ``metrics`` (Prometheus),
  ``dashboard`` (the bounded frame log behind ``GET /dashboard``).
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
