apiVersion: 1
providers:
  - name: calwatch
    folder: Calwatch
    type: file
    options:
      path: /var/lib/grafana/dashboards
