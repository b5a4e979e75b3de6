//! The service's meters for an operator (Prometheus): what the stations did (cycles accepted,
//! refusals by code, halts, alarms raised), how fast (round trip, commit, law step) and what
//! holds now (state, alarms active by priority, robot online, database and Zenoh session up,
//! stations hosted).
//!
//! Counters and histograms are recorded where things happen (the station host, the Zenoh
//! adapter, the shared store's commits); the gauges of what holds now are set just before
//! each scrape by the exporter (`src/exporter.rs`) from the stations' views. This module
//! knows no station, store or adapter: it is told names and numbers. Names, units and
//! labels are listed in `docs/operator.md` ("Metrics"); times are in seconds.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::{Registry, Unit};

/// The label of a metric per station.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StationLabel {
    station: String,
}

/// A refusal's station and wire code (`proto/README.md`).
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RefusalLabels {
    station: String,
    code: String,
}

/// An alarm's station, priority and code.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct AlarmLabels {
    station: String,
    priority: String,
    code: String,
}

/// A station and the code of the alarm that halted it.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct HaltLabels {
    station: String,
    code: String,
}

/// Whether a commit went through.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ResultLabel {
    result: String,
}

/// A station and one of its priorities or states.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct PriorityLabels {
    station: String,
    priority: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StateLabels {
    station: String,
    state: String,
}

/// The station label of a refusal that reached no station (an id nobody configured): one
/// value, so that a stranger's ids cannot grow the number of series.
pub const UNKNOWN_STATION: &str = "-";

/// The learning states a station can be in (`proto/README.md`), one gauge each.
pub const STATES: [&str; 5] = ["learning", "converged", "paused", "halted", "idle"];

/// The alarm priorities (`proto/README.md`), one gauge each.
pub const PRIORITIES: [&str; 3] = ["high", "medium", "low"];

/// What holds for one hosted station at a scrape.
#[derive(Debug, Clone, PartialEq)]
pub struct StationNow {
    /// Station id.
    pub station: String,
    /// Its learning state (one of [`STATES`]).
    pub state: String,
    /// Alarms shown and active, per priority (of [`PRIORITIES`]).
    pub alarms_active: Vec<(String, usize)>,
    /// Whether the liveliness token of the robot it serves is present.
    pub robot_online: bool,
}

/// What holds for the instance at a scrape.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceNow {
    /// The database answered a read.
    pub database_up: bool,
    /// The Zenoh session is open.
    pub zenoh_up: bool,
    /// The configured stations, each with whether this instance hosts it now (holds its
    /// lease, under HA).
    pub hosted: Vec<(String, bool)>,
    /// The hosted stations.
    pub stations: Vec<StationNow>,
}

struct Meters {
    registry: Registry,
    cycles: Family<StationLabel, Counter>,
    refusals: Family<RefusalLabels, Counter>,
    halts: Family<HaltLabels, Counter>,
    alarms_raised: Family<AlarmLabels, Counter>,
    alarms_active: Family<PriorityLabels, Gauge>,
    state: Family<StateLabels, Gauge>,
    robot_online: Family<StationLabel, Gauge>,
    hosted: Family<StationLabel, Gauge>,
    lease_changes: Family<StationLabel, Counter>,
    round_trip: Histogram,
    commit: Family<ResultLabel, Histogram, fn() -> Histogram>,
    law_step: Histogram,
    database_up: Gauge,
    zenoh_up: Gauge,
    /// One scrape at a time sets the gauges and encodes them.
    scrape: Mutex<()>,
}

/// The meters of one service instance (cheap to clone: shared).
#[derive(Clone)]
pub struct Telemetry(Arc<Meters>);

impl std::fmt::Debug for Telemetry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Telemetry")
    }
}

impl Default for Telemetry {
    fn default() -> Self {
        Self::new()
    }
}

/// Latency buckets from 50 us to about 1.6 s, doubling: a cycle's round trip is about a
/// millisecond (`docs/performance.md`), a law step 0.3-4 ms, a commit 0.5-1 ms on a local disk.
fn latency() -> Histogram {
    Histogram::new(exponential_buckets(50e-6, 2.0, 16))
}

impl Telemetry {
    /// Fresh meters, all at zero, named `rehab_ilc_*`.
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("rehab_ilc");
        let m = Meters {
            cycles: Family::default(),
            refusals: Family::default(),
            halts: Family::default(),
            alarms_raised: Family::default(),
            alarms_active: Family::default(),
            state: Family::default(),
            robot_online: Family::default(),
            hosted: Family::default(),
            lease_changes: Family::default(),
            round_trip: latency(),
            commit: Family::new_with_constructor(latency as fn() -> Histogram),
            law_step: latency(),
            database_up: Gauge::default(),
            zenoh_up: Gauge::default(),
            scrape: Mutex::new(()),
            registry: Registry::default(),
        };
        registry.register(
            "cycles_accepted",
            "Cycles accepted and committed (a retry counts once)",
            m.cycles.clone(),
        );
        registry.register(
            "refusals",
            "Submissions refused, by wire code (proto/README.md)",
            m.refusals.clone(),
        );
        registry.register(
            "halts",
            "Cycles whose high alarm halted the station (a hazardous measurement, or a fault \
             under the halt policy), by the alarm's code",
            m.halts.clone(),
        );
        registry.register(
            "alarms_raised",
            "Alarms raised, by priority and code",
            m.alarms_raised.clone(),
        );
        registry.register(
            "alarms_active",
            "Alarms shown and present now, by priority",
            m.alarms_active.clone(),
        );
        registry.register(
            "station_state",
            "1 for the learning state the station is in, 0 for the others",
            m.state.clone(),
        );
        registry.register(
            "robot_online",
            "1 while the liveliness token of the station's robot is present",
            m.robot_online.clone(),
        );
        registry.register(
            "station_hosted",
            "1 while this instance hosts the station (holds its lease under HA)",
            m.hosted.clone(),
        );
        registry.register(
            "lease_changes",
            "Times this instance took or gave up a station",
            m.lease_changes.clone(),
        );
        registry.register_with_unit(
            "round_trip",
            "A cycle's submission over Zenoh, from the query's arrival to its answer",
            Unit::Seconds,
            m.round_trip.clone(),
        );
        registry.register_with_unit(
            "commit",
            "A cycle's commit, its wait for the grouped commit included, by result (ok, error)",
            Unit::Seconds,
            m.commit.clone(),
        );
        registry.register_with_unit(
            "law_step",
            "The learning law's step for an accepted cycle",
            Unit::Seconds,
            m.law_step.clone(),
        );
        registry.register(
            "database_up",
            "1 while the database answers a read",
            m.database_up.clone(),
        );
        registry.register(
            "zenoh_up",
            "1 while the Zenoh session is open",
            m.zenoh_up.clone(),
        );
        Self(Arc::new(Meters { registry, ..m }))
    }

    /// A new cycle of `station` was accepted and committed; if it was learned from, the
    /// law's step took `law_step` s.
    pub fn cycle_accepted(&self, station: &str, law_step: Option<f64>) {
        let label = station_label(station);
        self.0.cycles.get_or_create(&label).inc();
        if let Some(seconds) = law_step.filter(|s| s.is_finite() && *s >= 0.0) {
            self.0.law_step.observe(seconds);
        }
    }

    /// A submission to `station` (or [`UNKNOWN_STATION`]) was refused with wire code `code`.
    pub fn refused(&self, station: &str, code: &str) {
        self.0
            .refusals
            .get_or_create(&RefusalLabels {
                station: station.to_string(),
                code: code.to_string(),
            })
            .inc();
    }

    /// A cycle of `station` raised the high alarm `code` that halted the station.
    pub fn halt(&self, station: &str, code: &str) {
        self.0
            .halts
            .get_or_create(&HaltLabels {
                station: station.to_string(),
                code: code.to_string(),
            })
            .inc();
    }

    /// `station` raised an alarm.
    pub fn alarm_raised(&self, station: &str, priority: &str, code: &str) {
        self.0
            .alarms_raised
            .get_or_create(&AlarmLabels {
                station: station.to_string(),
                priority: priority.to_string(),
                code: code.to_string(),
            })
            .inc();
    }

    /// This instance took (`true`) or gave up `station`. A station taken shows its counters
    /// from zero at once (so that a rate or an increase has a start).
    pub fn hosting(&self, station: &str, hosted: bool) {
        let label = station_label(station);
        if hosted {
            let _ = self.0.cycles.get_or_create(&label);
            // the refusal an operator pages on (a full disk) has a series from zero
            let _ = self.0.refusals.get_or_create(&RefusalLabels {
                station: station.to_string(),
                code: "storage".into(),
            });
        }
        self.0.lease_changes.get_or_create(&label).inc();
        self.0.hosted.get_or_create(&label).set(i64::from(hosted));
    }

    /// A submission's round trip took `took`.
    pub fn round_trip(&self, took: Duration) {
        self.0.round_trip.observe(took.as_secs_f64());
    }

    /// A cycle's commit took `took`, and went through (`ok`) or failed.
    pub fn commit(&self, took: Duration, ok: bool) {
        self.0
            .commit
            .get_or_create(&ResultLabel {
                result: if ok { "ok" } else { "error" }.into(),
            })
            .observe(took.as_secs_f64());
    }

    /// The meters in the OpenMetrics text format, after setting the gauges to `now`.
    pub fn scrape(&self, now: &InstanceNow) -> String {
        let m = &self.0;
        let _one = m.scrape.lock().unwrap_or_else(|p| p.into_inner());
        m.database_up.set(i64::from(now.database_up));
        m.zenoh_up.set(i64::from(now.zenoh_up));
        for (station, hosted) in &now.hosted {
            m.hosted
                .get_or_create(&station_label(station))
                .set(i64::from(*hosted));
        }
        // a station given up shows no state and no alarms here (its owner shows them)
        m.state.clear();
        m.alarms_active.clear();
        m.robot_online.clear();
        for s in &now.stations {
            m.robot_online
                .get_or_create(&station_label(&s.station))
                .set(i64::from(s.robot_online));
            for state in STATES {
                m.state
                    .get_or_create(&StateLabels {
                        station: s.station.clone(),
                        state: state.to_string(),
                    })
                    .set(i64::from(s.state == state));
            }
            for priority in PRIORITIES {
                let n = s
                    .alarms_active
                    .iter()
                    .filter(|(p, _)| p == priority)
                    .map(|(_, n)| *n)
                    .sum::<usize>();
                m.alarms_active
                    .get_or_create(&PriorityLabels {
                        station: s.station.clone(),
                        priority: priority.to_string(),
                    })
                    .set(i64::try_from(n).unwrap_or(i64::MAX));
            }
        }
        let mut text = String::new();
        // writing into a String cannot fail
        let _ = prometheus_client::encoding::text::encode(&mut text, &m.registry);
        text
    }
}

fn station_label(station: &str) -> StationLabel {
    StationLabel {
        station: station.to_string(),
    }
}

/// The content type of [`Telemetry::scrape`]'s text.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

#[cfg(test)]
mod tests {
    use super::*;

    fn now(state: &str, high: usize) -> InstanceNow {
        InstanceNow {
            database_up: true,
            zenoh_up: false,
            hosted: vec![("s1".into(), true), ("s2".into(), false)],
            stations: vec![StationNow {
                station: "s1".into(),
                state: state.into(),
                alarms_active: vec![("high".into(), high)],
                robot_online: true,
            }],
        }
    }

    #[test]
    fn counters_histograms_and_gauges_are_encoded() {
        let t = Telemetry::new();
        t.cycle_accepted("s1", Some(0.002));
        t.cycle_accepted("s1", Some(0.003));
        t.cycle_accepted("s1", None);
        t.refused("s1", "wrong_cycle");
        t.refused(UNKNOWN_STATION, "unknown_station");
        t.halt("s1", "moment_above_threshold");
        t.alarm_raised("s1", "high", "moment_above_threshold");
        t.round_trip(Duration::from_micros(800));
        t.commit(Duration::from_micros(600), true);
        t.hosting("s1", true);
        let text = t.scrape(&now("halted", 1));
        for line in [
            "rehab_ilc_cycles_accepted_total{station=\"s1\"} 3",
            "rehab_ilc_refusals_total{station=\"s1\",code=\"wrong_cycle\"} 1",
            "rehab_ilc_refusals_total{station=\"-\",code=\"unknown_station\"} 1",
            "rehab_ilc_halts_total{station=\"s1\",code=\"moment_above_threshold\"} 1",
            "rehab_ilc_refusals_total{station=\"s1\",code=\"storage\"} 0",
            "rehab_ilc_robot_online{station=\"s1\"} 1",
            "rehab_ilc_alarms_raised_total{station=\"s1\",priority=\"high\",code=\"moment_above_threshold\"} 1",
            "rehab_ilc_alarms_active{station=\"s1\",priority=\"high\"} 1",
            "rehab_ilc_alarms_active{station=\"s1\",priority=\"low\"} 0",
            "rehab_ilc_station_state{station=\"s1\",state=\"halted\"} 1",
            "rehab_ilc_station_state{station=\"s1\",state=\"learning\"} 0",
            "rehab_ilc_station_hosted{station=\"s1\"} 1",
            "rehab_ilc_station_hosted{station=\"s2\"} 0",
            "rehab_ilc_law_step_seconds_count 2",
            "rehab_ilc_round_trip_seconds_count 1",
            "rehab_ilc_commit_seconds_count{result=\"ok\"} 1",
            "rehab_ilc_database_up 1",
            "rehab_ilc_zenoh_up 0",
        ] {
            assert!(text.lines().any(|l| l == line), "no {line:?} in\n{text}");
        }
        assert!(text.ends_with("# EOF\n"), "{text}");
    }

    #[test]
    fn a_scrape_shows_only_the_stations_hosted_now() {
        let t = Telemetry::new();
        let _ = t.scrape(&now("learning", 0));
        let text = t.scrape(&InstanceNow {
            stations: Vec::new(),
            ..now("learning", 0)
        });
        assert!(!text.contains("station_state{"), "{text}");
        assert!(!text.contains("alarms_active{"), "{text}");
        assert!(!text.contains("robot_online{"), "{text}");
    }
}
