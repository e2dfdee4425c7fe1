"""One router per resource: ``frames`` (uploads), ``vehicles`` (the store and detections),
``info`` (what a client negotiates), ``health`` (liveness, readiness), ``metrics``
(Prometheus)."""

__all__: list[str] = []
