# Prometheus for the F-Cooper stack (compose.yaml): scrape the edge's /metrics.
global:
  scrape_interval: 5s       # the fleet uploads at 1 Hz; 5 s keeps rate() over 1m meaningful
  evaluation_interval: 15s

scrape_configs:
  - job_name: fcooper-edge
    metrics_path: /metrics
    static_configs:
      - targets: ["edge:8000"]
  - job_name: prometheus
    static_configs:
      - targets: ["127.0.0.1:9090"]
