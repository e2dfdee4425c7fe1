# Grafana with the stack's Prometheus datasource and the F-Cooper dashboard provisioned
# (baked in: no host paths in compose.yaml).
ARG BASE=grafana/grafana-oss:11.6.1
FROM ${BASE}
COPY provisioning/ /etc/grafana/provisioning/
COPY dashboards/ /var/lib/grafana-dashboards/
