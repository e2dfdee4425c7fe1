# Prometheus with the stack's scrape configuration baked in (no host paths in compose.yaml).
ARG BASE=prom/prometheus:v2.53.4
FROM ${BASE}
COPY prometheus.yml prometheus-replicas.yml /etc/prometheus/
