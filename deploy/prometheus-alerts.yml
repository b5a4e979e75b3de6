# Alert rules for rehab-ilc (docs/operator.md, "Alarms to page on"). Times are deliberately
# longer than a therapist's reaction: the ward sees a halt at once on the dashboard; these
# page IT when something stays wrong.
groups:
  - name: rehab-ilc
    rules:
      - alert: RehabIlcStationHalted
        # a station halted (by a hazard, a fault or a therapist) and not resumed for 10 minutes,
        # on whichever instance hosts it (a station that moves keeps its timer)
        expr: max by (station) (rehab_ilc_station_state{state="halted"}) == 1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "Station {{ $labels.station }} has been halted for more than 10 minutes"
          description: "A hazard, a fault or a therapist halted it; only a therapist resumes it on the dashboard."
      - alert: RehabIlcDatabaseDown
        expr: rehab_ilc_database_up == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "rehab-ilc on {{ $labels.instance }} cannot read its database"
          description: "Cycles are refused with `storage` until it answers again (nothing acknowledged is lost)."
      - alert: RehabIlcZenohDown
        # the session closed (it does not close when a router is lost: RehabIlcRobotOffline
        # covers robots that cannot reach the service)
        expr: rehab_ilc_zenoh_up == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "rehab-ilc on {{ $labels.instance }} has closed its Zenoh session: robots cannot reach it"
      - alert: RehabIlcRobotOffline
        # a station in a session whose robot's token has been gone for 5 minutes: the robot,
        # its network, or the router between them
        expr: |
          max by (station) (rehab_ilc_robot_online == 0
            and on (instance, station) rehab_ilc_station_state{state!="idle"} == 1)
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "The robot of station {{ $labels.station }} has been offline for 5 minutes during a session"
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
