apiVersion: 1
providers:
  - name: fcooper
    folder: F-Cooper
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana-dashboards
