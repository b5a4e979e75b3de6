# Alert rules for rehab-ilc (docs/operator.md, "Alarms to page on"). Times are deliberately
# longer than a therapist's reaction: the ward sees a halt at once on the dashboard; these
# page IT when something stays wrong.
groups:
  - name: rehab-ilc
    rules:
      - alert: RehabIlcStationHalted
        # a station halted (by a hazard or a therapist) and not resumed for 10 minutes
        expr: max by (instance, station) (rehab_ilc_station_state{state="halted"}) == 1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "Station {{ $labels.station }} has been halted for more than 10 minutes"
          description: "A hazard or a therapist halted it; only a therapist resumes it on the dashboard."
      - alert: RehabIlcDatabaseDown
        expr: rehab_ilc_database_up == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "rehab-ilc on {{ $labels.instance }} cannot read its database"
          description: "Cycles are refused with `storage` until it answers again (nothing acknowledged is lost)."
      - alert: RehabIlcZenohDown
        expr: rehab_ilc_zenoh_up == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "rehab-ilc on {{ $labels.instance }} has no Zenoh session: robots cannot reach it"
      - alert: RehabIlcScrapeFailed
        expr: up{job="rehab-ilc"} == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "rehab-ilc on {{ $labels.instance }} does not answer /metrics"
      - alert: RehabIlcLeaseFlapping
        # under HA, a station taken or given up more than 4 times in 10 minutes
        expr: sum by (station) (increase(rehab_ilc_lease_changes_total[10m])) > 4
        for: 0m
        labels:
          severity: warning
        annotations:
          summary: "Station {{ $labels.station }} moves between instances ({{ $value }} changes in 10 minutes)"
          description: "Check the instances' clocks, load and their link to PostgreSQL (deploy/ha.md)."
      - alert: RehabIlcStorageRefusals
        expr: sum by (instance, station) (increase(rehab_ilc_refusals_total{code="storage"}[5m])) > 0
        for: 0m
        labels:
          severity: critical
        annotations:
          summary: "Station {{ $labels.station }}: cycles refused because the database could not commit them (disk full?)"
