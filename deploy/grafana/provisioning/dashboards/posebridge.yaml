apiVersion: 1
providers:
  - name: posebridge
    folder: posebridge
    type: file
    disableDeletion: true
    options:
      path: /var/lib/grafana/dashboards
