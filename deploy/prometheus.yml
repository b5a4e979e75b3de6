# Prometheus scrape job for rehab-ilc (docs/operator.md, "Metrics").
# rehab-ilc serves GET /metrics when `[metrics]` is configured (deploy/rehab-ilc.toml) or
# `serve --metrics ADDR` is given; the default address is loopback 127.0.0.1:9464, so run
# Prometheus on the same host, or set `[metrics] listen` to a management network's address.
# With two instances on PostgreSQL (deploy/ha.md), list both: each reports the stations it
# hosts now, and `rehab_ilc_station_hosted` says which one that is.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - prometheus-alerts.yml

scrape_configs:
  - job_name: rehab-ilc
    static_configs:
      - targets:
          - 127.0.0.1:9464
