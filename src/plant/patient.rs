//! Simulated patients for the virtual robot: the linear plant with a knee-type-specific,
//! documented mismatch and seeded measurement noise.
//!
//! Provisional: these stand in until the physically grounded leg-press patient model exists
//! (patient-model issue); the mismatch figures are chosen, not measured.

use nalgebra::DVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::{LinearPlant, OperatingPoint};
use crate::model::FirstOrderChannel;

/// Knee alignment of a simulated patient.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KneeType {
    /// Varus (bow-legged): larger adduction moment.
    Varus,
    /// Normal alignment.
    Normal,
    /// Valgus (knock-kneed): the moment changes sign.
    Valgus,
}

impl KneeType {
    /// Parses `varus`, `normal` or `valgus`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "varus" => Some(Self::Varus),
            "normal" => Some(Self::Normal),
            "valgus" => Some(Self::Valgus),
            _ => None,
        }
    }

    /// `(moment gain factor, flexion gain factor, moment offset [Nm])` against the nominal model:
    /// varus (1.3, 0.8, +14 Nm), normal (0.7, 1.3, +8 Nm), valgus (1.2, 0.7, -10 Nm). Every
    /// offset can be compensated within alpha in [-2.5, 2.5] deg (at most 1.6 deg).
    pub fn mismatch(self) -> (f64, f64, f64) {
        match self {
            Self::Varus => (1.3, 0.8, 14.0),
            Self::Normal => (0.7, 1.3, 8.0),
            Self::Valgus => (1.2, 0.7, -10.0),
        }
    }
}

/// Standard deviation of the measurement noise: 0.05 Nm on M, 0.1 deg on Theta.
pub const MEASUREMENT_NOISE: [f64; 2] = [0.05, 0.1];

/// A simulated patient: plant plus seeded noise (same seed, same measurements).
#[derive(Debug, Clone)]
pub struct SimulatedPatient {
    /// The noise-free plant.
    pub plant: LinearPlant,
    noise: [f64; 2],
    rng: ChaCha8Rng,
}

impl SimulatedPatient {
    /// A patient of the given knee type, sampled every `ts` seconds.
    pub fn new(knee: KneeType, ts: f64, seed: u64) -> Self {
        let (km, kt, offset) = knee.mismatch();
        let (m, t) = (
            FirstOrderChannel::PAPER_MOMENT,
            FirstOrderChannel::PAPER_FLEXION,
        );
        Self {
            plant: LinearPlant {
                channels: [
                    FirstOrderChannel {
                        gain: km * m.gain,
                        tau: m.tau,
                    },
                    FirstOrderChannel {
                        gain: kt * t.gain,
                        tau: t.tau,
                    },
                ],
                m_offset: offset,
                op: OperatingPoint::PAPER,
                ts,
            },
            noise: MEASUREMENT_NOISE,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// One cycle: the plant's response plus noise.
    pub fn run(&mut self, input: &DVector<f64>) -> DVector<f64> {
        let mut y = self.plant.run(input);
        for (i, v) in y.iter_mut().enumerate() {
            let sd = self.noise[i % 2];
            if sd > 0.0 {
                if let Ok(n) = Normal::new(0.0, sd) {
                    *v += n.sample(&mut self.rng);
                }
            }
        }
        y
    }
}
