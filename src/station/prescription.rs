//! A patient's prescription: what a session trains (range of motion, cycle duration, sets and
//! repetitions, the moment alarm, the learning law), and the Theta reference it gives.

use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use super::config::MOMENT_ALARM_RANGE;
use crate::problem::LawName;
use crate::signal::interleave;

/// The most sets a session may have (a prescription's, with the sets a therapist added).
pub const MAX_SETS: u32 = 20;

/// What a patient's sessions train; every field has a default (the paper's cycle).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Prescription {
    /// Knee flexion range of motion `[least, most]` [deg, flexion positive]: each cycle
    /// extends from `most` to `least` and flexes back (Theta = -flexion in the protocol's
    /// convention, `proto/README.md`). Default `[20, 70]`, the paper's reference.
    pub flexion_deg: [f64; 2],
    /// Cycle duration [s] (default 7); the samples per cycle follow from the station's
    /// sample time, `duration / ts + 1`.
    pub duration_s: f64,
    /// Sets per session (default 3).
    pub sets: u32,
    /// Repetitions (cycles) per set (default 10).
    pub repetitions: u32,
    /// Rest between sets [s] (default 60).
    pub rest_s: f64,
    /// Alarm threshold on the measured |M| [Nm] (default 40), in `[5, 150]`.
    pub moment_alarm: f64,
    /// The learning law (default AOILC), with the station's weights if it is the station's law
    /// and the paper's otherwise.
    pub law: LawName,
}

impl Default for Prescription {
    fn default() -> Self {
        Self {
            flexion_deg: [20.0, 70.0],
            duration_s: 7.0,
            sets: 3,
            repetitions: 10,
            rest_s: 60.0,
            moment_alarm: 40.0,
            law: LawName::Aoilc,
        }
    }
}

/// Shortest and longest cycle a prescription may ask for [s].
pub const DURATION_RANGE: (f64, f64) = (2.0, 20.0);
/// Flexion a prescription may span [deg]: from full extension to deep flexion, within the
/// measured-data alarm's default range.
pub const FLEXION_RANGE: (f64, f64) = (0.0, 110.0);

impl Prescription {
    /// Checks every field; `Err((field, why))` names the first that is out of range.
    pub fn check(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        let [least, most] = self.flexion_deg;
        let (lo, hi) = FLEXION_RANGE;
        if !(least.is_finite()
            && most.is_finite()
            && lo <= least
            && least + 5.0 <= most
            && most <= hi)
        {
            return bad(
                "flexion_deg",
                format!("[{least}, {most}] must span at least 5 deg within [{lo}, {hi}]"),
            );
        }
        let (dlo, dhi) = DURATION_RANGE;
        if !(self.duration_s.is_finite() && (dlo..=dhi).contains(&self.duration_s)) {
            return bad(
                "duration_s",
                format!("{} must lie in [{dlo}, {dhi}] s", self.duration_s),
            );
        }
        if !(1..=MAX_SETS).contains(&self.sets) {
            return bad("sets", format!("{} must lie in 1..={MAX_SETS}", self.sets));
        }
        if !(1..=100).contains(&self.repetitions) {
            return bad(
                "repetitions",
                format!("{} must lie in 1..=100", self.repetitions),
            );
        }
        if !(self.rest_s.is_finite() && (0.0..=3600.0).contains(&self.rest_s)) {
            return bad("rest_s", format!("{} must lie in [0, 3600] s", self.rest_s));
        }
        let (mlo, mhi) = MOMENT_ALARM_RANGE;
        if !(self.moment_alarm.is_finite() && (mlo..=mhi).contains(&self.moment_alarm)) {
            return bad(
                "moment_alarm",
                format!("{} must lie in [{mlo}, {mhi}] Nm", self.moment_alarm),
            );
        }
        Ok(())
    }

    /// Samples per cycle at sample time `ts` [s]: `round(duration / ts) + 1`.
    pub fn samples(&self, ts: f64) -> usize {
        (self.duration_s / ts).round() as usize + 1
    }

    /// The prescribed knee angle Theta [deg] per sample: the paper's shape (eq. 7) stretched to
    /// the range of motion and the duration,
    /// `r_Theta(t) = -most + (most - least) (t (T - t) / (T/2)^2)^2`, `T = (samples - 1) ts`
    /// (the paper's `-70 + 50 (t (7 - t) / 12.25)^2` for the default).
    pub fn theta(&self, samples: usize, ts: f64) -> Vec<f64> {
        let [least, most] = self.flexion_deg;
        (0..samples)
            .map(|k| -most + (most - least) * shape(k, samples, ts))
            .collect()
    }

    /// The lifted reference `[r_M(0), r_Theta(0), ...]` with `r_M = 0`.
    pub fn reference(&self, samples: usize, ts: f64) -> DVector<f64> {
        interleave(&[vec![0.0; samples], self.theta(samples, ts)])
    }
}

/// `(t (T - t) / (T/2)^2)^2` at sample k: 0 at the start and end of the cycle, 1 half way.
fn shape(k: usize, samples: usize, ts: f64) -> f64 {
    let period = samples.saturating_sub(1) as f64 * ts;
    let half_sq = (period / 2.0).powi(2);
    let t = k as f64 * ts;
    if half_sq > 0.0 {
        (t * (period - t) / half_sq).powi(2)
    } else {
        0.0
    }
}

/// The path phase of sample k (`proto/README.md`, "Path phase"): the position along the
/// prescribed motion, 0 at the start of the extension, 1 at its end (full extension, half way
/// through the cycle), and on to 2 at the end of the flexion back: `shape` on the way out,
/// `2 - shape` on the way back. It depends on `k / (samples - 1)` alone, whatever the range of
/// motion.
pub fn path_phase(k: usize, samples: usize, ts: f64) -> f64 {
    let s = shape(k, samples, ts);
    if 2 * k < samples.saturating_sub(1) {
        s
    } else {
        2.0 - s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::paper_reference;

    #[test]
    fn the_default_prescription_is_the_papers_reference() {
        let p = Prescription::default();
        assert_eq!(p.samples(0.1), 71);
        let (a, b) = (p.reference(71, 0.1), paper_reference(71, 0.1));
        assert!((a - b).amax() < 1e-12);
    }

    #[test]
    fn the_path_phase_runs_from_0_over_1_to_2() {
        for samples in [21, 71, 141] {
            let ph: Vec<f64> = (0..samples).map(|k| path_phase(k, samples, 0.1)).collect();
            assert!(ph[0].abs() < 1e-12 && (ph[samples - 1] - 2.0).abs() < 1e-12);
            assert!((ph[(samples - 1) / 2] - 1.0).abs() < 1e-12);
            assert!(ph.windows(2).all(|w| w[1] >= w[0]), "monotone");
        }
    }

    #[test]
    fn out_of_range_fields_are_named() {
        let cases = [
            Prescription {
                flexion_deg: [70.0, 20.0],
                ..Default::default()
            },
            Prescription {
                duration_s: 1.0,
                ..Default::default()
            },
            Prescription {
                sets: 0,
                ..Default::default()
            },
            Prescription {
                repetitions: 0,
                ..Default::default()
            },
            Prescription {
                rest_s: -1.0,
                ..Default::default()
            },
            Prescription {
                moment_alarm: 2.0,
                ..Default::default()
            },
        ];
        let fields = [
            "flexion_deg",
            "duration_s",
            "sets",
            "repetitions",
            "rest_s",
            "moment_alarm",
        ];
        for (p, f) in cases.iter().zip(fields) {
            assert_eq!(p.check().unwrap_err().0, f);
        }
        assert!(Prescription::default().check().is_ok());
    }
}
