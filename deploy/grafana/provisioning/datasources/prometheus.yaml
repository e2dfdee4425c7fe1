apiVersion: 1
datasources:
  - name: Prometheus
    uid: fcooper-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 5s   # prometheus.yml's scrape_interval
