//! Hostile input over the real interfaces (issue #31, point 5): a real service (`App`,
//! in-process, SQLite in a temporary directory) with four stations, and a real Zenoh client
//! session over TCP loopback that sends every input as a query and classifies the answer; and
//! the `step` format through its entry point (`parse_problem`, `prepare`, the law, the reply
//! checked against the problem's limits), a sample of it through the `rehab-ilc step` binary.
//!
//! Per input, one of:
//!
//! - a cycle for `rehab/<station>/cycle` (most inputs): the valid cycle a simulated knee gives
//!   on the station's pending trajectory, with one field made wrong, mutated bytes of it,
//!   arbitrary bytes, the valid cycle as it is (or broken off, or in a lot of white space), the
//!   last accepted cycle again (a retry) or changed (a duplicate), oversized payloads; with no
//!   attachment, a robot id, or an attachment that is no robot id;
//! - a `trajectory` or `status` query with a random attachment (and sometimes a payload);
//! - a query to a station nobody hosts;
//! - a `step` problem: the example with one field wrong, mutated bytes, arbitrary text.
//!
//! The fate of each is counted: accepted (by the law's status), a hazard (recorded, the
//! station halts: the reply is the halt trajectory), a retry (the same answer, nothing
//! new), refused (by error code), a hang (no answer within 10 s), a crash (`internal`: a
//! station's thread died, or the `step` binary died of a signal), or a wrong answer (several
//! replies, an undecodable reply, a refusal that changed the station, an acceptance of what
//! must be refused, a reply that is not what the station serves now, a solved step outside
//! its limits, the binary disagreeing with the library). After a hazard the station is
//! resumed through its handle (sometimes only after checking that it refuses and its
//! trajectory says halt) and its alarms acknowledged. At every 1000th new cycle of a station,
//! and at the end, the cycles stored for it are counted against the new cycles it
//! acknowledged; at the end every station must still accept a valid cycle. A hang, a crash
//! or a wrong answer fails the campaign. The one defect the 10^6 campaign found (a huge
//! finite reading whose figures overflowed to infinity, sent and stored as `null`) is fixed
//! (`src/station/submit.rs`, `FIGURE_BOUND`) and kept as a regression test below; the
//! campaign's `KNOWN DEFECT` class (a defect kept as an ignored test) is empty since.
//!
//! `cargo test --test fuzz_zenoh` runs a few thousand inputs (`FUZZ_ZENOH_INPUTS`,
//! `FUZZ_ZENOH_SEED`); `cargo test --test fuzz_zenoh -- --ignored --nocapture` the on-demand
//! campaign of 10^6 (same variables; parts with distinct seeds add up).

mod common;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::fuzz::{arbitrary_or_framed, mutated, structured, STEP_SITES};
use common::service::{config, session, start, trajectory};
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::{RngAlgorithm, TestRng, TestRunner};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rehab_ilc::host::StationHandle;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::problem::parse_problem;
use rehab_ilc::protocol::{
    decode_strict, wire_name, AlarmPriority, CycleMsg, ErrorCode, ErrorMsg, LearningState,
    StatusMsg, TrajectoryMsg, MAX_CYCLE_BYTES,
};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::station::{check_robot_id, Control, MAX_ROBOT_ID};
use serde_json::{json, Value};
use zenoh::query::ConsolidationMode;

const EXAMPLE: &str = include_str!("../proto/examples/step-aoilc.json");

/// The stations of the service; one worker each, running side by side.
const STATIONS: [&str; 4] = ["fz-1", "fz-2", "fz-3", "fz-4"];

/// How long a query may wait for its answer before it counts as a hang.
const TIMEOUT: Duration = Duration::from_secs(10);

/// One step input in this many (each worker's first included) goes through the
/// `rehab-ilc step` binary as well.
const CLI_EVERY: u64 = 1000;

// ---------------------------------------------------------------------------------------
// Inputs: the sites of the shared strategies (`common::fuzz`)

const CYCLE_SITES: &[&str] = &[
    "/cycle", "/alpha/*", "/y/*", "/m/*", "/theta/*", "/force/*", "/alpha", "/y", "/m", "/theta",
    "/force", "/aborted",
];

// ---------------------------------------------------------------------------------------
// Fates

/// What became of an input, for the assertions (the counts go by [`Fate::name`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Class {
    Accepted,
    Hazard,
    Retry,
    Refused,
    /// A defect already kept as an ignored regression test (counted, reported, not failed).
    Known,
    Hang,
    Crash,
    Wrong,
}

struct Fate {
    class: Class,
    name: String,
}

fn fate(class: Class, name: impl Into<String>) -> Fate {
    Fate {
        class,
        name: name.into(),
    }
}

/// Counts of a campaign, shared by its workers.
#[derive(Default)]
struct Tally {
    inputs: u64,
    by_class: BTreeMap<Class, u64>,
    by_fate: BTreeMap<String, u64>,
    /// The first failures (hang, crash, wrong answer) and known defects, with their input.
    failures: Vec<String>,
}

impl Tally {
    fn count(&mut self, f: &Fate, input: impl FnOnce() -> String) {
        self.inputs += 1;
        *self.by_class.entry(f.class).or_default() += 1;
        *self.by_fate.entry(f.name.clone()).or_default() += 1;
        if f.class >= Class::Known && self.failures.len() < 20 {
            self.failures.push(format!("{}: {}", f.name, input()));
        }
    }

    fn class(&self, c: Class) -> u64 {
        self.by_class.get(&c).copied().unwrap_or(0)
    }

    /// How many inputs of `interface` (the fates' first word) had a fate `pred` holds for.
    fn of(&self, interface: &str, pred: impl Fn(&str) -> bool) -> u64 {
        self.by_fate
            .iter()
            .filter(|(f, _)| f.starts_with(interface) && pred(f))
            .map(|(_, n)| n)
            .sum()
    }

    fn print(&self) {
        for (f, n) in &self.by_fate {
            println!("  {n:>9}  {f}");
        }
        for f in &self.failures {
            println!("  FAILURE or KNOWN DEFECT: {f}");
        }
    }
}

/// A printable excerpt of bytes.
fn shown(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    let cut: String = text.chars().take(1500).collect();
    if cut.len() < text.len() {
        format!("{cut:?}... ({} bytes)", bytes.len())
    } else {
        format!("{cut:?}")
    }
}

// ---------------------------------------------------------------------------------------
// Queries

/// Every reply to one query (`Ok` a reply, `Err` a `reply_err`), none when it timed out.
async fn query(
    s: &zenoh::Session,
    key: &str,
    payload: Option<Vec<u8>>,
    attachment: Option<Vec<u8>>,
) -> Vec<Result<Vec<u8>, Vec<u8>>> {
    let mut g = s
        .get(key)
        .consolidation(ConsolidationMode::None)
        .timeout(TIMEOUT);
    if let Some(p) = payload {
        g = g.payload(p);
    }
    if let Some(a) = attachment {
        g = g.attachment(a);
    }
    let replies = g.await.unwrap();
    let mut out = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        out.push(match r.result() {
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(e) => Err(e.payload().to_bytes().into_owned()),
        });
    }
    out
}

/// The one reply of `replies`, or the fate that says why there is not exactly one.
fn one(
    replies: Vec<Result<Vec<u8>, Vec<u8>>>,
    what: &str,
) -> Result<Result<Vec<u8>, ErrorMsg>, Fate> {
    if replies.len() != 1 {
        return Err(if replies.is_empty() {
            fate(
                Class::Hang,
                format!("{what}: HANG (no answer within {TIMEOUT:?})"),
            )
        } else {
            fate(
                Class::Wrong,
                format!("{what}: WRONG {} replies", replies.len()),
            )
        });
    }
    match replies.into_iter().next().unwrap() {
        Ok(payload) => Ok(Ok(payload)),
        Err(e) => match serde_json::from_slice::<ErrorMsg>(&e) {
            Ok(e) if e.code == ErrorCode::Internal => Err(fate(
                Class::Crash,
                format!("{what}: CRASH internal ({})", e.message),
            )),
            Ok(e) => Ok(Err(e)),
            Err(_) => Err(fate(
                Class::Wrong,
                format!("{what}: WRONG undecodable error reply {}", shown(&e)),
            )),
        },
    }
}

// ---------------------------------------------------------------------------------------
// A worker: one station, its inputs in order

/// What a refusal must leave as it was.
#[derive(Debug, PartialEq)]
struct Pending {
    trajectory: TrajectoryMsg,
    cycle: u64,
    state: LearningState,
    last: Option<u64>,
    aborted: u64,
}

fn pending(h: &StationHandle) -> Pending {
    let v = h.view();
    Pending {
        trajectory: v.trajectory,
        cycle: v.status.cycle,
        state: v.status.state,
        last: v.status.last.map(|m| m.cycle),
        aborted: v.status.aborted_cycles,
    }
}

struct Worker {
    station: String,
    handle: StationHandle,
    session: zenoh::Session,
    db: rusqlite::Connection,
    runner: TestRunner,
    rng: ChaCha8Rng,
    patient: LegPressPatient,
    /// The valid cycle for the pending trajectory (made again when the trajectory changes).
    valid: Option<(TrajectoryMsg, CycleMsg, String)>,
    /// The payload of the last new cycle the station acknowledged.
    last: Option<Vec<u8>>,
    /// New cycles the station acknowledged (accepted or recorded as a hazard): its rows.
    stored: u64,
    /// The station halted on a hazard: `Some(true)` if the next input is sent before it is
    /// resumed (and must be refused, or answered as a retry), `Some(false)` if it is resumed
    /// first.
    halted: Option<bool>,
    hangs: u64,
    step_inputs: u64,
    /// A solved step problem went through the binary.
    cli_solved: bool,
    tally: Arc<Mutex<Tally>>,
}

/// Whether the figures of the station's last cycle hold a number that is not finite (the
/// defect of [`a_huge_finite_reading_keeps_the_status_decodable_and_the_station_restartable`]).
fn overflowed(h: &StationHandle) -> bool {
    h.view().status.last.is_some_and(|m| {
        [
            m.rmse_m,
            m.rmse_theta,
            m.max_abs_m,
            m.max_abs_theta_error,
            m.rms_alpha_change,
            m.solve_seconds,
        ]
        .iter()
        .any(|v| !v.is_finite())
    })
}

/// The cycles stored for `station`.
fn rows(db: &rusqlite::Connection, station: &str) -> u64 {
    db.query_row(
        "SELECT COUNT(*) FROM cycles c JOIN sessions s ON c.session = s.id WHERE s.station = ?1",
        [station],
        |r| r.get::<_, i64>(0),
    )
    .unwrap() as u64
}

impl Worker {
    fn draw<S: Strategy>(&mut self, s: S) -> S::Value {
        s.new_tree(&mut self.runner).unwrap().current()
    }

    /// The valid cycle for what the station serves now.
    fn valid(&mut self) -> (CycleMsg, String) {
        let t = self.handle.view().trajectory;
        if self.valid.as_ref().map_or(true, |(vt, _, _)| *vt != t) {
            let msg = run_cycle(&mut self.patient, &t);
            let text = serde_json::to_string(&msg).unwrap();
            self.valid = Some((t, msg, text));
        }
        let (_, msg, text) = self.valid.as_ref().unwrap();
        (msg.clone(), text.clone())
    }

    /// An attachment: none, a robot id, or something that is no robot id; and whether it is
    /// one (or none).
    fn attachment(&mut self) -> (Option<Vec<u8>>, bool) {
        let r: f64 = self.rng.random();
        let a: Vec<u8> = if r < 0.8 {
            return (None, true);
        } else if r < 0.9 {
            self.draw("[A-Za-z0-9][A-Za-z0-9._@-]{0,40}").into_bytes()
        } else {
            match self.rng.random_range(0..6) {
                0 => Vec::new(),
                1 => vec![0xff, 0xfe, b'a'],
                2 => b"robot one".to_vec(),
                3 => "r".repeat(MAX_ROBOT_ID + 1).into_bytes(),
                4 => b"-robot".to_vec(),
                _ => self.draw(proptest::collection::vec(any::<u8>(), 0..80)),
            }
        };
        let ok = std::str::from_utf8(&a).is_ok_and(|t| check_robot_id(t).is_ok());
        (Some(a), ok)
    }

    /// A cycle payload.
    fn cycle_payload(&mut self) -> Vec<u8> {
        let (valid, text) = self.valid();
        let doc = serde_json::to_value(&valid).unwrap();
        let r = self.rng.random_range(0..1000);
        match r {
            0..450 => self.draw(structured(doc, CYCLE_SITES)).1.into_bytes(),
            450..600 => self.draw(mutated(text)),
            600..680 => self.draw(arbitrary_or_framed(text)),
            680..790 => text.into_bytes(),
            790..850 => {
                // broken off; now and then one array one sample short
                let n = self.rng.random_range(1..valid.alpha.len());
                let mut msg = valid.broken_off(n);
                if self.rng.random_bool(0.25) && n > 1 {
                    match self.rng.random_range(0..5) {
                        0 => msg.alpha.pop(),
                        1 => msg.y.pop(),
                        2 => msg.m.pop(),
                        3 => msg.theta.pop(),
                        _ => msg.force.as_mut().and_then(|f| f.pop()),
                    };
                }
                serde_json::to_vec(&msg).unwrap()
            }
            850..990 => match self.last.clone() {
                // a retry of the last accepted cycle, as it was sent, or with a field changed
                Some(last) if r < 920 => last,
                Some(last) => match serde_json::from_slice::<Value>(&last) {
                    Ok(doc) => self.draw(structured(doc, CYCLE_SITES)).1.into_bytes(),
                    Err(_) => self.draw(mutated(String::from_utf8_lossy(&last).into())),
                },
                None => text.into_bytes(),
            },
            _ => match self.rng.random_range(0..4) {
                // large: the valid cycle in 64-300 kB of white space (decoded off Zenoh's
                // thread), a payload above the limit, or more samples than any station has
                0 | 1 => {
                    let pad = " ".repeat(self.rng.random_range(64 << 10..300 << 10));
                    format!("{pad}{text}\n").into_bytes()
                }
                2 => vec![b' '; MAX_CYCLE_BYTES + self.rng.random_range(1..1000)],
                _ => {
                    let mut doc = doc;
                    doc["m"] = json!(vec![0.0; 10_001]);
                    doc.to_string().into_bytes()
                }
            },
        }
    }

    /// One input; its fate.
    async fn input(&mut self) -> (Fate, String) {
        if self.halted.is_none() && self.handle.view().status.state == LearningState::Halted {
            // halted by an input whose answer was lost (a hang)
            self.halted = Some(false);
        }
        match self.halted.take() {
            Some(true) => {
                let f = self.cycle(true).await;
                self.resume().await;
                return f;
            }
            Some(false) => self.resume().await,
            None => {}
        }
        let r = self.rng.random_range(0..1000);
        match r {
            0..40 => self.read().await,
            40..60 => self.unknown_station().await,
            60..260 => self.step().await,
            _ => self.cycle(false).await,
        }
    }

    /// A cycle submitted over Zenoh; `halted`: the station is halted (after a hazard).
    async fn cycle(&mut self, halted: bool) -> (Fate, String) {
        let payload = self.cycle_payload();
        let (attachment, robot_ok) = self.attachment();
        let before = pending(&self.handle);
        let key = format!("rehab/{}/cycle", self.station);
        let replies = query(
            &self.session,
            &key,
            Some(payload.clone()),
            attachment.clone(),
        )
        .await;
        let input = || {
            format!(
                "{key} attachment {:?} payload {}",
                attachment.as_deref().map(String::from_utf8_lossy),
                shown(&payload)
            )
        };
        let reply = match one(replies, "cycle") {
            Ok(r) => r,
            Err(f) => {
                if f.class == Class::Hang {
                    self.hangs += 1;
                }
                // what the station did with it is unknown: count its rows again
                self.stored = rows(&self.db, &self.station);
                self.last = None;
                return (f, input());
            }
        };
        let after = pending(&self.handle);
        let f = match reply {
            Err(e) => {
                if after != before {
                    fate(
                        Class::Wrong,
                        format!(
                            "cycle: WRONG refusal {} changed the station",
                            wire_name(&e.code)
                        ),
                    )
                } else if matches!(e.code, ErrorCode::NotFinite | ErrorCode::OutOfRange) {
                    fate(Class::Wrong, "cycle: WRONG a hazard refused")
                } else if e
                    .expected_cycle
                    .is_some_and(|c| c != before.trajectory.cycle)
                {
                    fate(
                        Class::Wrong,
                        "cycle: WRONG expected_cycle is not the pending cycle",
                    )
                } else if !robot_ok && e.code != ErrorCode::Malformed {
                    fate(
                        Class::Wrong,
                        "cycle: WRONG no robot id, not refused as malformed",
                    )
                } else {
                    let what = if halted { "cycle (halted)" } else { "cycle" };
                    fate(
                        Class::Refused,
                        format!("{what}: refused {}", wire_name(&e.code)),
                    )
                }
            }
            Ok(bytes) => match serde_json::from_slice::<TrajectoryMsg>(&bytes) {
                Err(_) => fate(Class::Wrong, "cycle: WRONG undecodable trajectory"),
                Ok(t) if t != after.trajectory => fate(
                    Class::Wrong,
                    "cycle: WRONG reply is not the trajectory it serves",
                ),
                Ok(_) if !robot_ok => fate(Class::Wrong, "cycle: WRONG accepted with no robot id"),
                Ok(t) if t.alpha.iter().chain(&t.y).any(|v| !v.is_finite()) => {
                    fate(Class::Wrong, "cycle: WRONG non-finite trajectory")
                }
                Ok(_) if after.cycle == before.cycle => {
                    if after != before {
                        fate(Class::Wrong, "cycle: WRONG a retry changed the station")
                    } else if halted {
                        fate(Class::Retry, "cycle (halted): retry answered alike")
                    } else {
                        fate(Class::Retry, "cycle: retry answered alike")
                    }
                }
                Ok(_) if after.cycle != before.cycle + 1 => {
                    fate(Class::Wrong, "cycle: WRONG the cycle number jumped")
                }
                Ok(_) if halted => fate(Class::Wrong, "cycle: WRONG accepted while halted"),
                Ok(t) => {
                    self.stored += 1;
                    self.last = Some(payload.clone());
                    self.new_cycle(&t, &payload, before.cycle)
                }
            },
        };
        if self.stored % 1000 == 0 && f.class == Class::Accepted {
            let n = rows(&self.db, &self.station);
            if n != self.stored {
                return (
                    fate(
                        Class::Wrong,
                        format!(
                            "store: WRONG {n} cycles stored, {} acknowledged",
                            self.stored
                        ),
                    ),
                    input(),
                );
            }
        }
        (f, input())
    }

    /// The fate of a new cycle the station answered with `t`.
    fn new_cycle(&mut self, t: &TrajectoryMsg, payload: &[u8], cycle: u64) -> Fate {
        let status = self.handle.view().status;
        let decoded = decode_strict::<CycleMsg>(payload).ok();
        let hazardous = decoded.as_ref().is_some_and(|m| {
            m.alpha
                .iter()
                .chain(&m.y)
                .chain(&m.m)
                .chain(&m.theta)
                .chain(m.force.iter().flatten())
                .any(|v| !v.is_finite())
                || m.force.iter().flatten().any(|f| *f < 0.0 || *f > 6000.0)
                || m.m.iter().any(|v| v.abs() > 150.0)
                || m.theta.iter().any(|v| !(-140.0..=10.0).contains(v))
        });
        if t.halt {
            if status.state != LearningState::Halted {
                return fate(
                    Class::Wrong,
                    "cycle: WRONG halt trajectory, station not halted",
                );
            }
            let mut codes: Vec<String> = status
                .alarms
                .iter()
                .filter(|a| a.cycle == cycle && a.priority == AlarmPriority::High)
                .map(|a| a.code.to_string())
                .collect();
            codes.sort();
            codes.dedup();
            // check the halt over Zenoh before resuming, now and then
            self.halted = Some(self.rng.random_bool(0.25));
            let known = if overflowed(&self.handle) {
                "; KNOWN DEFECT: its figures overflow"
            } else {
                ""
            };
            fate(
                Class::Hazard,
                format!("cycle: hazard ({}{known})", codes.join(", ")),
            )
        } else if hazardous {
            fate(
                Class::Wrong,
                "cycle: WRONG a hazardous value accepted without a halt",
            )
        } else {
            let how = status.last.map_or("?".to_string(), |m| {
                serde_json::to_value(m.status)
                    .ok()
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default()
            });
            let aborted = if decoded.is_some_and(|m| m.aborted) {
                ", aborted"
            } else {
                ""
            };
            fate(Class::Accepted, format!("cycle: accepted ({how}{aborted})"))
        }
    }

    /// After a hazard: the station's trajectory over Zenoh says halt; a therapist resumes it
    /// (through the handle) and acknowledges its alarms.
    async fn resume(&mut self) {
        let t = trajectory(&self.session, &self.station).await;
        assert!(t.halt, "{}: a halted station serves {t:?}", self.station);
        let resumed = self.handle.control(Control::Resume, "fuzz").await;
        assert_eq!(resumed.ok(), Some(true), "{}: resume", self.station);
        self.acknowledge().await;
        assert!(
            !self.handle.view().trajectory.halt,
            "{}: resumed",
            self.station
        );
    }

    async fn acknowledge(&mut self) {
        for a in self.handle.view().status.alarms {
            if a.acknowledged_by.is_none() {
                let _ = self
                    .handle
                    .control(Control::Acknowledge { alarm: a.id }, "fuzz")
                    .await;
            }
        }
    }

    /// A `trajectory` or `status` query, with a random attachment and sometimes a payload.
    async fn read(&mut self) -> (Fate, String) {
        let trajectory = self.rng.random_bool(0.5);
        let kind = if trajectory { "trajectory" } else { "status" };
        let key = format!("rehab/{}/{kind}", self.station);
        let (attachment, robot_ok) = self.attachment();
        let payload = if self.rng.random_bool(0.2) {
            Some(self.draw(proptest::collection::vec(any::<u8>(), 0..200)))
        } else {
            None
        };
        let before = pending(&self.handle);
        let input = format!(
            "{key} attachment {:?}",
            attachment.as_deref().map(String::from_utf8_lossy)
        );
        let reply = match one(query(&self.session, &key, payload, attachment).await, kind) {
            Ok(r) => r,
            Err(f) => return (f, input),
        };
        let f = match reply {
            Err(e) if !robot_ok && e.code == ErrorCode::Malformed => fate(
                Class::Refused,
                format!("{kind}: refused malformed (attachment)"),
            ),
            Err(e) => fate(Class::Wrong, format!("{kind}: WRONG refused {e:?}")),
            Ok(_) if !robot_ok => fate(Class::Wrong, format!("{kind}: WRONG answered no robot id")),
            Ok(bytes) if trajectory => match serde_json::from_slice::<TrajectoryMsg>(&bytes) {
                Ok(t) if t == before.trajectory => fate(Class::Accepted, "trajectory: answered"),
                _ => fate(Class::Wrong, "trajectory: WRONG not the pending trajectory"),
            },
            Ok(bytes) => match serde_json::from_slice::<StatusMsg>(&bytes) {
                Ok(s) if s.cycle == before.cycle && s.state == before.state => {
                    fate(Class::Accepted, "status: answered")
                }
                Ok(s) => fate(
                    Class::Wrong,
                    format!(
                        "status: WRONG cycle {} {:?}, the station is at {} {:?}",
                        s.cycle, s.state, before.cycle, before.state
                    ),
                ),
                Err(_) if overflowed(&self.handle) => fate(
                    Class::Known,
                    "status: KNOWN DEFECT undecodable, an infinite figure sent as null \
                     (a_huge_finite_reading_keeps_the_status_decodable_and_the_station_restartable)",
                ),
                Err(e) => fate(
                    Class::Wrong,
                    format!("status: WRONG undecodable ({e}): {}", shown(&bytes)),
                ),
            },
        };
        (f, input)
    }

    /// A query to a station nobody hosts.
    async fn unknown_station(&mut self) -> (Fate, String) {
        let id: String = self.draw("[a-zA-Z0-9_-]{1,40}");
        let kind = ["cycle", "trajectory", "status"][self.rng.random_range(0..3)];
        let key = format!("rehab/{id}/{kind}");
        let payload = (kind == "cycle").then(|| self.valid().1.into_bytes());
        let (attachment, _) = self.attachment();
        let input = key.clone();
        if STATIONS.contains(&id.as_str()) {
            return (
                fate(Class::Refused, "unknown station: (a hosted id drawn)"),
                input,
            );
        }
        let f = match one(
            query(&self.session, &key, payload, attachment).await,
            "unknown station",
        ) {
            Err(f) => f,
            Ok(Err(e)) if e.code == ErrorCode::UnknownStation => {
                fate(Class::Refused, "unknown station: refused unknown_station")
            }
            Ok(other) => fate(Class::Wrong, format!("unknown station: WRONG {other:?}")),
        };
        (f, input)
    }

    /// A `step` problem through the library (and now and then the binary).
    async fn step(&mut self) -> (Fate, String) {
        let doc: Value = serde_json::from_str(EXAMPLE).unwrap();
        let compact = doc.to_string();
        let bytes = match self.rng.random_range(0..4) {
            0 | 1 => self.draw(structured(doc, STEP_SITES)).1.into_bytes(),
            2 => self.draw(mutated(compact)),
            _ => match self.rng.random_range(0..4) {
                0 => format!(" \n{EXAMPLE}\t").into_bytes(),
                _ => self.draw("\\PC{0,2000}").into_bytes(),
            },
        };
        self.step_inputs += 1;
        let input = shown(&bytes);
        let (f, code, bytes) = match tokio::task::spawn_blocking(move || {
            let (f, code) = step_fate(&bytes);
            (f, code, bytes)
        })
        .await
        {
            Ok(done) => done,
            Err(_) => return (fate(Class::Crash, "step: CRASH panicked"), input),
        };
        // the binary too: one input in CLI_EVERY, and the first solved one
        let first_solved = f.class == Class::Accepted && !self.cli_solved;
        if f.class > Class::Refused || !(self.step_inputs % CLI_EVERY == 1 || first_solved) {
            return (f, input);
        }
        self.cli_solved |= f.class == Class::Accepted;
        let f = match tokio::task::spawn_blocking(move || step_cli(&bytes)).await {
            Ok(Some(c)) if c == code => fate(f.class, format!("{} [binary too]", f.name)),
            Ok(Some(c)) => fate(
                Class::Wrong,
                format!(
                    "step: WRONG the binary exits {c}, the library says {code} ({})",
                    f.name
                ),
            ),
            Ok(None) => fate(Class::Crash, "step: CRASH the binary died of a signal"),
            Err(_) => fate(Class::Crash, "step: CRASH the binary could not be run"),
        };
        (f, input)
    }
}

/// The fate of bytes given to `rehab-ilc step`, and the exit code that says so.
fn step_fate(bytes: &[u8]) -> (Fate, i32) {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return (fate(Class::Refused, "step: refused, not UTF-8"), 1);
    };
    let problem = match parse_problem(text) {
        Ok(p) => p,
        Err(_) => return (fate(Class::Refused, "step: refused malformed"), 2),
    };
    let prepared = match problem.prepare() {
        Ok(p) => p,
        Err(e) => {
            let field: String = e
                .field
                .split(['[', '.'])
                .next()
                .unwrap_or_default()
                .to_string();
            return (
                fate(Class::Refused, format!("step: refused invalid ({field})")),
                2,
            );
        }
    };
    match prepared.run() {
        Err(_) => (fate(Class::Refused, "step: law failed"), 3),
        Ok(outcome) => {
            if outcome.input.iter().any(|v| !v.is_finite()) {
                (fate(Class::Wrong, "step: WRONG non-finite input"), 0)
            } else if prepared.limits.check(&outcome.input).is_err() {
                (
                    fate(
                        Class::Wrong,
                        "step: WRONG input outside the problem's limits",
                    ),
                    0,
                )
            } else {
                (fate(Class::Accepted, "step: solved"), 0)
            }
        }
    }
}

/// The exit code of `rehab-ilc step` given `bytes` on stdin; `None` if it died of a signal.
fn step_cli(bytes: &[u8]) -> Option<i32> {
    use std::io::Write;
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .arg("step")
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let _ = stdin.write_all(bytes);
    drop(stdin);
    child.wait().unwrap().code()
}

// ---------------------------------------------------------------------------------------
// The campaign

/// Runs `inputs` inputs from `seed` against a fresh service; returns the counts and the
/// wall time.
async fn campaign(inputs: u64, seed: u64) -> (Tally, Duration) {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &STATIONS)).await;
    let s = session(port).await;
    for id in STATIONS {
        trajectory(&s, id).await; // connected, and every station answers
    }
    let tally = Arc::new(Mutex::new(Tally::default()));
    let done = Arc::new(AtomicU64::new(0));
    let t0 = Instant::now();
    let progress = {
        let (done, tally) = (Arc::clone(&done), Arc::clone(&tally));
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(Duration::from_secs(60)).await;
                let n = done.load(Ordering::Relaxed);
                let t = tally.lock().unwrap();
                let classes: Vec<String> = t
                    .by_class
                    .iter()
                    .map(|(c, n)| format!("{c:?} {n}"))
                    .collect();
                eprintln!(
                    "fuzz-zenoh progress: {n} of {inputs} inputs, {:.0} s, {:.0} inputs/s; {}",
                    t0.elapsed().as_secs_f64(),
                    n as f64 / t0.elapsed().as_secs_f64(),
                    classes.join(", ")
                );
            }
        })
    };
    let workers = STATIONS.len() as u64;
    let mut tasks = Vec::new();
    for (w, id) in STATIONS.iter().enumerate() {
        let share = inputs / workers + u64::from((w as u64) < inputs % workers);
        let mut seed32 = [0u8; 32];
        seed32[..8].copy_from_slice(&seed.to_le_bytes());
        seed32[8] = w as u8;
        let mut worker = Worker {
            station: id.to_string(),
            handle: service.station(id).unwrap(),
            session: s.clone(),
            db: common::service_db(dir.path()),
            runner: TestRunner::new_with_rng(
                ProptestConfig::default(),
                TestRng::from_seed(RngAlgorithm::ChaCha, &seed32),
            ),
            rng: ChaCha8Rng::seed_from_u64(seed ^ ((w as u64 + 1) << 56)),
            patient: LegPressPatient::new(
                KneeType::Normal,
                0.1,
                SimulationOptions {
                    seed: seed.wrapping_add(w as u64),
                    ..SimulationOptions::default()
                },
            ),
            valid: None,
            last: None,
            stored: 0,
            halted: None,
            hangs: 0,
            step_inputs: 0,
            cli_solved: false,
            tally: Arc::clone(&tally),
        };
        let done = Arc::clone(&done);
        tasks.push(tokio::spawn(async move {
            for i in 0..share {
                let (f, input) = worker.input().await;
                worker.tally.lock().unwrap().count(&f, || input);
                done.fetch_add(1, Ordering::Relaxed);
                if i % 200 == 199 && worker.handle.view().status.alarms.len() > 16 {
                    worker.acknowledge().await;
                }
                if worker.hangs >= 3 {
                    eprintln!(
                        "fuzz-zenoh: {} hangs at {}: worker stops",
                        worker.hangs, worker.station
                    );
                    break;
                }
            }
            worker
        }));
    }
    let mut workers = Vec::new();
    for t in tasks {
        workers.push(t.await.expect("a worker panicked"));
    }
    let elapsed = t0.elapsed();
    progress.abort();
    // the end: every station accepts a valid cycle, and holds exactly what it acknowledged
    for w in &mut workers {
        if w.handle.view().status.state == LearningState::Halted {
            w.resume().await;
        }
        let (_, text) = w.valid();
        let key = format!("rehab/{}/cycle", w.station);
        let reply = one(
            query(&w.session, &key, Some(text.into_bytes()), None).await,
            "final",
        );
        let t: TrajectoryMsg = match reply {
            Ok(Ok(bytes)) => serde_json::from_slice(&bytes).unwrap(),
            other => panic!(
                "{}: a valid cycle at the end: {:?}",
                w.station,
                other.map_err(|f| f.name)
            ),
        };
        assert_eq!(t, w.handle.view().trajectory, "{}", w.station);
        w.stored += 1;
        assert_eq!(
            rows(&w.db, &w.station),
            w.stored,
            "{}: the cycles stored are the cycles acknowledged",
            w.station
        );
    }
    let stored: u64 = workers.iter().map(|w| w.stored).sum();
    let total: i64 = common::service_db(dir.path())
        .query_row("SELECT COUNT(*) FROM cycles", [], |r| r.get(0))
        .unwrap();
    assert_eq!(total as u64, stored, "every stored cycle was acknowledged");
    drop(workers);
    s.close().await.unwrap();
    tokio::time::timeout(Duration::from_secs(30), service.close())
        .await
        .expect("the service closes");
    let tally = Arc::try_unwrap(tally).ok().unwrap().into_inner().unwrap();
    println!(
        "fuzz-zenoh seed {seed}: {} inputs in {:.1} s ({:.0} inputs/s); {stored} cycles stored",
        tally.inputs,
        elapsed.as_secs_f64(),
        tally.inputs as f64 / elapsed.as_secs_f64()
    );
    (tally, elapsed)
}

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The assertions of both campaigns.
fn judge(t: &Tally, inputs: u64) {
    t.print();
    let classes: Vec<String> = t
        .by_class
        .iter()
        .map(|(c, n)| format!("{c:?} {n}"))
        .collect();
    println!("  by class: {}", classes.join(", "));
    assert_eq!(t.inputs, inputs, "every input ran");
    for c in [Class::Hang, Class::Crash, Class::Wrong] {
        assert_eq!(t.class(c), 0, "{c:?}: {:#?}", t.failures);
    }
    // neither decoder accepts or refuses everything
    let cycles = t.of("cycle", |_| true);
    let accepted = t.of("cycle", |f| f.contains("accepted"));
    let hazards = t.of("cycle", |f| f.contains("hazard"));
    let refused = t.of("cycle", |f| f.contains("refused"));
    assert!(
        accepted * 10 >= cycles,
        "cycles: {accepted} of {cycles} accepted"
    );
    assert!(
        refused * 5 >= cycles,
        "cycles: {refused} of {cycles} refused"
    );
    assert!(hazards > 0, "no hazard among {cycles} cycles");
    let steps = t.of("step", |_| true);
    let solved = t.of("step", |f| f.contains("solved"));
    assert!(solved * 20 >= steps, "steps: {solved} of {steps} solved");
    assert!(
        (steps - solved) * 5 >= steps,
        "steps: {solved} of {steps} solved"
    );
}

/// A few thousand inputs (`FUZZ_ZENOH_INPUTS`, default 3000; `FUZZ_ZENOH_SEED`, default 1).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_input_over_zenoh_is_answered_and_refusals_change_nothing() {
    let inputs = env("FUZZ_ZENOH_INPUTS", 3000);
    let (t, _) = campaign(inputs, env("FUZZ_ZENOH_SEED", 1)).await;
    judge(&t, inputs);
}

/// On demand: 10^6 inputs over Zenoh and the `step` format (`FUZZ_ZENOH_INPUTS`,
/// `FUZZ_ZENOH_SEED` for the parts of a campaign run in parts); prints the count of every
/// fate and the rate. The figures of the run in four parts (seeds 201-204) are in `docs/testing.md`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "long: a million inputs (about 8 min on 2 cores)"]
async fn a_million_inputs_over_zenoh_and_the_step_format() {
    let inputs = env("FUZZ_ZENOH_INPUTS", 1_000_000);
    let (t, _) = campaign(inputs, env("FUZZ_ZENOH_SEED", 1_000_001)).await;
    judge(&t, inputs);
}

/// Found by the campaign (seed 1, 3000 inputs), fixed since (the figures of an implausible
/// cycle are computed from readings bounded by `FIGURE_BOUND`): a finite reading too large
/// to square
/// (`m[k] = 1e308`; here `1e155` at one sample) is a hazard and halts the station, as it
/// should, but the cycle's figures overflow (`rmse_m` infinite), JSON has no infinity, so the
/// figures go out and are stored as `null`: the status reply is no `StatusMsg`, and the
/// service no longer starts on that database (`storage: invalid type: null, expected f64`),
/// none of its stations.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_huge_finite_reading_keeps_the_status_decodable_and_the_station_restartable() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = None;
    let (service, port) = start(|port| {
        let c = config(dir.path(), port, &["fz-1"]);
        cfg = Some(c.clone());
        c
    })
    .await;
    let cfg = cfg.unwrap();
    let s = session(port).await;
    let first = trajectory(&s, "fz-1").await;
    let mut patient =
        LegPressPatient::new(KneeType::Normal, first.ts, SimulationOptions::default());
    let mut msg = run_cycle(&mut patient, &first);
    msg.m[0] = 1e155;
    let payload = serde_json::to_string(&msg).unwrap();
    let next = common::service::get(&s, "rehab/fz-1/cycle", Some(payload))
        .await
        .expect("a hazard is never refused");
    let next: TrajectoryMsg = serde_json::from_str(&next).unwrap();
    assert!(next.halt, "the station halts");
    let mut wrong = Vec::new();
    let status = common::service::get(&s, "rehab/fz-1/status", None)
        .await
        .unwrap();
    if let Err(e) = serde_json::from_str::<StatusMsg>(&status) {
        wrong.push(format!("the status is no StatusMsg ({e}): {status}"));
    }
    s.close().await.unwrap();
    service.close().await;
    // the same service started again on the same database
    let deadline = Instant::now() + Duration::from_secs(10);
    let restarted = loop {
        match rehab_ilc::app::App::start(&cfg).await {
            Err(e) if common::ports::in_use(&e.to_string()) && Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            other => break other,
        }
    };
    match restarted {
        Err(e) => wrong.push(format!("the service does not start again: {e}")),
        Ok(service) => {
            let v = service.station("fz-1").expect("hosted").view();
            if (v.status.cycle, v.status.state) != (next.cycle, LearningState::Halted) {
                wrong.push(format!(
                    "after a restart the station is at cycle {} {:?}, not {} halted",
                    v.status.cycle, v.status.state, next.cycle
                ));
            }
            service.close().await;
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}
