# Prometheus for the scale-out stack (compose.scale.yaml): scrape every edge replica. "edge"
# resolves to each replica compose runs (Docker's DNS); a DNS lookup finds them all, and a
# replica that comes or goes is picked up within the refresh interval.
global:
  scrape_interval: 5s
  evaluation_interval: 15s

scrape_configs:
  - job_name: fcooper-edge
    metrics_path: /metrics
    dns_sd_configs:
      - names: ["edge"]
        type: A
        port: 8000
        refresh_interval: 15s
  - job_name: prometheus
    static_configs:
      - targets: ["127.0.0.1:9090"]
