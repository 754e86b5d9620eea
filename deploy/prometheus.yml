# Prometheus for the compose fleet: scrape every Calwatch daemon, load Calwatch's alert rules.
# Outside compose, where metrics.public is false, give the scrape a read token:
#   authorization: {type: Bearer, credentials_file: /etc/prometheus/calwatch-read.token}
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - /etc/prometheus/calwatch-rules.yml

scrape_configs:
  - job_name: calwatch
    metrics_path: /metrics
    static_configs:
      - targets: ["calwatch-site-a:8000"]
        labels: {site: a}
      - targets: ["calwatch-site-b:8000"]
        labels: {site: b}
