apiVersion: 1
providers:
  - name: multigrasp
    folder: multigrasp
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
