"""One router per resource: ``frames`` (uploads), ``vehicles`` (the store and detections),
``info`` (what a client negotiates), ``health`` (liveness, readiness), ``metrics``
(Prometheus), ``dashboard`` (the built-in page and its JSON)."""

__all__: list[str] = []
