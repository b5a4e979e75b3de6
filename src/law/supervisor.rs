//! The learning supervisor (issue #12 item 4): a wrapper around any law that watches the
//! cycle-to-cycle error and input, shortens the law's steps by a re-identified per-channel gain
//! factor, backs off when the moment error grows after a learning step, and tells a
//! disturbance from model mismatch. [`super::LawConfig::build`] does not add it
//! ([`super::LawConfig::build_supervised`] does); every station runs its law under it.
//!
//! Like every law it is a deterministic function of (model, limits, reference, history): its
//! state (gain factors, step scale, best cycle) is re-derived from the history at every step
//! ([`LearningSupervisor::assess`]), so a replayed session supervises identically.
//!
//! Notation per cycle pair `(j-1, j)`: `du = u_j - u_{j-1}`, `p = G du` (the model's predicted
//! output change), `dy = y_j - y_{j-1}`, subscript `c` an output channel's samples, `n = N + 1`
//! samples, `sigma_c` the measurement noise of channel c.
//!
//! 1. **Significance.** The input change is significant on channel c when `||p_c|| > k sigma_c
//!    sqrt(n)` (`k` = [`SupervisorSettings::significance`]); an error change after an insignificant
//!    input change is a disturbance, never mismatch.
//! 2. **Gain factor.** After a significant change, `g_raw = <dy_c, p_c> / ||p_c||^2` (least squares
//!    of `dy_c = g p_c + d`), clamped to [`SupervisorSettings::gain_range`], and smoothed
//!    conservatively: `g <- max(g_raw, (g + g_raw) / 2)` (the first estimate replaces the prior
//!    [`SupervisorSettings::prior_gain`]). A `g_raw <= 0` (the plant answers against the model's
//!    direction: a plate mounted mirrored, the other leg) on M, when the error grew (step 4), the
//!    change was mismatch (step 5) and `g_raw >= -g_max` (a plausible gain, not a disturbance over
//!    a small step) in two significant steps without a change along the model's direction between
//!    them (one may be a disturbance coinciding with a step), is kept unclamped and stops every
//!    step on M for the session (`s_c = 0`); otherwise a `g_raw <= 0` identifies nothing. A change
//!    whose cause (step 5) is a disturbance identifies nothing on M.
//! 3. **Step length.** The law proposes `u_law`, i.e. `du_law = u_law - u_j` and the model's output
//!    change `q = G du_law`. Under the identified gain the error after a step of length `s` along
//!    it is `e_{j,c} - s g_c q_c`, smallest in the 2-norm at `s*_c = <e_{j,c}, q_c> / (g_c
//!    ||q_c||^2)` (an exact inversion `q = e` gives `1 / g_c`; a law already stepping short, like
//!    NOILC, gives `s* >= 1`). The next input is `u_{j+1} = u_j + s_c du_law` on input channel c
//!    with `s_c = b clamp(m s*_c, 0, 1)`, the margin `m` and the back-off factor `b` (input channel
//!    c paired with output channel c). Until every channel's gain is identified, and for a model
//!    with other than as many outputs as inputs, every input takes the smallest `s_c`: the law's
//!    direction is kept, so a full step on one channel cannot move the other's output through a
//!    coupling the model lacks (the leg's moment depends on the flexion) while that channel steps
//!    short. With `0 <= s_c <= 1` this is a per-channel convex combination of the admissible `u_j`
//!    and `u_law`, so (9d), (9e) and the last-sample rule still hold ([`super::finish_input`] makes
//!    them exact).
//! 4. **Back-off.** With `e_j = r - y_j` and `E_j = max_k |e_{M,j}(k)|` (channel 0), the part of
//!    the error the step explains is `e_attr = e_{M,j-1} - g_raw p_M` (`g_raw` unclamped). When the
//!    change was significant, `E_j > (1 + gamma) E_{j-1}` and `max |e_attr| > (1 + gamma) E_{j-1}`,
//!    learning made it worse: `b <- max(b_min, beta b)`, an alarm is raised and, when this is the
//!    last pair, the next input's moment channel (alpha) is the best input seen so far (smallest
//!    `E`; every channel of it for a model with other than as many outputs as inputs), the other
//!    channels take their step of 3., projected onto the limits. After a forward step (not a return
//!    to an earlier input) with `E_j < (1 - gamma) E_{j-1}`, `b <- min(1, rho b)`.
//! 5. **Cause of the last change** ([`ChangeCause`]): with the model's prediction error of the
//!    change `r_c = dy_c - p_c`: `Quiet` (insignificant input and output change), `Disturbance`
//!    (the output changed with an insignificant input change, or `r_c` is mostly orthogonal to
//!    `p_c`: `<r_c, p_c>^2 < 0.5 ||r_c||^2 ||p_c||^2`), `Mismatch` (`r_c` mostly along `p_c`),
//!    `Consistent` (`||r_c||` within the noise: the model predicted the change).
//! 6. **After a disturbance** the wrapped law sees the history from the last cycle on: the cycles
//!    before show a plant state that no longer holds, and AOILC would otherwise read the step in
//!    the moment as model uncertainty and stall (repeat the error for a cycle).
//! 7. **Aborted cycles** ([`CycleRecord::aborted`]): steps 1, 2, 4 and 5 compare a pair on the
//!    samples both cycles ran (`n` is their number, `E` the peak over them), and an aborted cycle
//!    is never the best input (its peak covers fewer samples).

use std::time::Instant;

use nalgebra::DVector;

use super::{finish_input, CycleRecord, LawError, LawName, LearningLaw, StepContext, StepOutcome};
use crate::solver::project_onto_step_inputs;

/// Consecutive significant steps on M that each grew the error against the model's direction
/// (a gain factor <= 0) before the supervisor takes the moment's sign as reversed.
const REVERSAL_EVIDENCE: usize = 2;

/// The supervisor's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SupervisorSettings {
    /// Measurement noise standard deviation per output channel `[M in Nm, Theta in deg]`.
    pub noise: Vec<f64>,
    /// `k` of the significance test `||(G du)_c|| > k sigma_c sqrt(n)`.
    pub significance: f64,
    /// Gain factor assumed per output channel until one is identified (a bound on the
    /// population's: 3x on M, 1x on Theta).
    pub prior_gain: Vec<f64>,
    /// Clamp of identified gain factors.
    pub gain_range: (f64, f64),
    /// Margin `m`: the step scale is `b clamp(m s*_c, 0, 1)`.
    pub margin: f64,
    /// `gamma`: relative growth of max |e_M| that counts as growth (and shrinkage as shrinkage).
    pub growth: f64,
    /// `beta`: factor on the back-off scale `b` at each back-off.
    pub backoff: f64,
    /// `rho`: factor on `b` after a forward step that shrank the error (at most 1).
    pub recovery: f64,
    /// `b_min`: smallest back-off scale.
    pub min_scale: f64,
}

impl Default for SupervisorSettings {
    /// Noise of the simulated patients (0.05 Nm, 0.1 deg), `k = 3`, prior 3x on M and 1x on
    /// Theta, gains clamped to 0.2-10, `m = 1`, `gamma = 5 %`, `beta = 0.5`, `rho = 1.5`,
    /// `b_min = 0.05`.
    fn default() -> Self {
        Self {
            noise: super::AOILC_N_NOISE.to_vec(),
            significance: 3.0,
            prior_gain: vec![3.0, 1.0],
            gain_range: (0.2, 10.0),
            margin: 1.0,
            growth: 0.05,
            backoff: 0.5,
            recovery: 1.5,
            min_scale: 0.05,
        }
    }
}

impl SupervisorSettings {
    /// The settings for a law on the force-scheduled model ([`super::ForceScheduled`]): the
    /// prior bound on the gain factor is 2x on M (what the force does not explain is the
    /// lever and the knee's laxity at full load), 1x on Theta; the rest as [`Default`].
    pub fn force_scheduled() -> Self {
        Self {
            prior_gain: vec![2.0, 1.0],
            ..Self::default()
        }
    }
}

/// What the last cycle's change is attributed to (output channel 0, M).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChangeCause {
    /// Only one cycle: nothing to compare.
    FirstCycle,
    /// Neither the input nor the output changed beyond the noise.
    Quiet,
    /// The model predicted the output change to within the noise.
    Consistent,
    /// The output changed in a way the input change does not explain (unchanged input, or a
    /// change mostly orthogonal to `G du`): a disturbance, no reason to re-identify or back off.
    Disturbance,
    /// The output change is mostly along `G du` but of another size: model mismatch.
    Mismatch,
}

/// The supervisor's assessment of a history and what it did to the law's proposal.
#[derive(Debug, Clone, PartialEq)]
pub struct SupervisorReport {
    /// Gain factor per output channel (identified, or the prior).
    pub gain: Vec<f64>,
    /// Whether each channel's gain factor has been identified.
    pub identified: Vec<bool>,
    /// Back-off scale `b`.
    pub backoff_scale: f64,
    /// Step length `s_c` applied per input channel (after [`LearningLaw::next_input`]; empty
    /// from [`LearningSupervisor::assess`] alone).
    pub step_scale: Vec<f64>,
    /// Back-offs in the history so far.
    pub backoffs: usize,
    /// The last cycle's error growth was caused by the step: the next input returns to the
    /// best input seen and an alarm is raised.
    pub alarm: bool,
    /// Cause of the last cycle's change.
    pub cause: ChangeCause,
    /// 0-based index of the cycle with the smallest max |e_M|.
    pub best_cycle: usize,
}

/// Wraps a law; implements [`LearningLaw`] itself (its `kind` is the wrapped law's).
pub struct LearningSupervisor {
    inner: Box<dyn LearningLaw>,
    settings: SupervisorSettings,
    last: Option<SupervisorReport>,
}

impl std::fmt::Debug for LearningSupervisor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearningSupervisor")
            .field("law", &self.inner.kind())
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

/// Channel `c` of an interleaved vector (every `channels`-th entry from `c`).
fn channel(v: &[f64], channels: usize, c: usize) -> impl Iterator<Item = f64> + '_ {
    v.chunks_exact(channels).map(move |sample| sample[c])
}

/// `sum_k a_c(k) b_c(k)` over the samples both cover.
fn dot_c(a: &DVector<f64>, b: &DVector<f64>, channels: usize, c: usize) -> f64 {
    channel(a.as_slice(), channels, c)
        .zip(channel(b.as_slice(), channels, c))
        .map(|(x, y)| x * y)
        .sum()
}

/// `max_k |v_c(k)|`.
fn max_abs_c(v: &[f64], channels: usize, c: usize) -> f64 {
    channel(v, channels, c).fold(0.0, |a, x| a.max(x.abs()))
}

/// Channel 0's sums over the samples two consecutive cycles both ran: with the predicted
/// change `p = G (u_j - u_(j-1))`, the measured change `dy = y_j - y_(j-1)` and the prediction
/// error `r = dy - p`: `dy'dy`, `r'r` and `r'p` (each summed sample by sample, in order).
struct Change {
    dydy: f64,
    rr: f64,
    rp: f64,
}

impl Change {
    /// One pass over the interleaved `p`, `y_(j-1)` and `y_j` (`channels` per sample); also
    /// fills `sums[c]` with channel `c`'s `(p'p, dy'p)`.
    fn between(
        p: &[f64],
        before: &[f64],
        after: &[f64],
        channels: usize,
        sums: &mut [(f64, f64)],
    ) -> Self {
        sums.fill((0.0, 0.0));
        let mut change = Change {
            dydy: 0.0,
            rr: 0.0,
            rp: 0.0,
        };
        let samples = p
            .chunks_exact(channels)
            .zip(before.chunks_exact(channels))
            .zip(after.chunks_exact(channels));
        for ((p, before), after) in samples {
            for (c, sum) in sums.iter_mut().enumerate() {
                let dy = after[c] - before[c];
                sum.0 += p[c] * p[c];
                sum.1 += dy * p[c];
            }
            let dy = after[0] - before[0];
            let r = dy - p[0];
            change.dydy += dy * dy;
            change.rr += r * r;
            change.rp += r * p[0];
        }
        change
    }
}

impl LearningSupervisor {
    /// Supervises `inner` with `settings`.
    pub fn new(inner: Box<dyn LearningLaw>, settings: SupervisorSettings) -> Self {
        Self {
            inner,
            settings,
            last: None,
        }
    }

    /// The report of the last step (`None` before the first).
    pub fn last_report(&self) -> Option<&SupervisorReport> {
        self.last.as_ref()
    }

    fn noise(&self, c: usize) -> f64 {
        self.settings.noise.get(c).copied().unwrap_or(0.0)
    }

    /// Re-derives the supervisor's state from the history (steps 1, 2, 4 and 5 of the module
    /// documentation), after [`StepContext::validate`].
    pub fn assess(&self, ctx: &StepContext<'_>) -> Result<SupervisorReport, LawError> {
        ctx.validate()?;
        let s = &self.settings;
        let m = ctx.system.outputs();
        let samples = ctx.system.samples();
        let h = ctx.history;
        let mut gain: Vec<f64> = (0..m)
            .map(|c| s.prior_gain.get(c).copied().unwrap_or(1.0))
            .collect();
        let mut identified = vec![false; m];
        let mut b = 1.0_f64;
        let mut backoffs = 0;
        let mut alarm = false;
        let mut cause = ChangeCause::FirstCycle;
        let mut reversals = 0;
        // per pair: each channel's (p'p, dy'p), and the gain estimates (storage reused)
        let mut sums = vec![(0.0, 0.0); m];
        let mut raw: Vec<Option<f64>> = Vec::with_capacity(m);
        // every cycle's tracking error, once
        let errors: Vec<DVector<f64>> = h.iter().map(|c| ctx.reference - &c.output).collect();
        // max |e_M| over the first `run` samples of cycle j
        let peak_over = |j: usize, run: usize| max_abs_c(&errors[j].as_slice()[..run * m], m, 0);
        let peaks: Vec<f64> = (0..h.len()).map(|j| peak_over(j, samples)).collect();
        let peak = |j: usize| peaks[j];
        // an aborted cycle's peak covers fewer samples: it is never the best to return to
        let complete = |j: usize| h[j].samples_run.is_none();
        let mut best = 0;
        for j in 1..h.len() {
            if complete(j) && (!complete(best) || peak(j) < peak(best)) {
                best = j;
            }
            // compare the pair on the samples both ran (all of them unless one was aborted)
            let run = CycleRecord::common_samples(&h[j - 1], &h[j], samples);
            let du = &h[j].input - &h[j - 1].input;
            let predicted = ctx.system.apply(&du);
            let change = Change::between(
                &predicted.as_slice()[..run * m],
                &h[j - 1].output.as_slice()[..run * m],
                &h[j].output.as_slice()[..run * m],
                m,
                &mut sums,
            );
            let n = run as f64;
            let threshold = |c: usize| s.significance * self.noise(c) * n.sqrt();
            // Least-squares gain factor of each channel the change excited (unclamped).
            raw.clear();
            raw.extend(
                sums.iter().enumerate().map(|(c, &(pp, dyp))| {
                    (pp.sqrt() > threshold(c) && pp > 0.0).then(|| dyp / pp)
                }),
            );
            let g0 = raw[0];
            // Cause of the change on channel 0.
            let (rr, pp) = (change.rr, sums[0].0);
            cause = if g0.is_none() {
                if change.dydy.sqrt() > threshold(0) * std::f64::consts::SQRT_2 {
                    ChangeCause::Disturbance
                } else {
                    ChangeCause::Quiet
                }
            } else if rr.sqrt() <= threshold(0) * std::f64::consts::SQRT_2 {
                ChangeCause::Consistent
            } else if change.rp.powi(2) >= 0.5 * rr * pp {
                ChangeCause::Mismatch
            } else {
                ChangeCause::Disturbance
            };
            // Growth after the step, judged on max |e_M|: the error grew, and so did the part
            // of it the step explains.
            let (before, now) = (peak_over(j - 1, run), peak_over(j, run));
            let grew = g0.is_some_and(|g| {
                let e_prev = &errors[j - 1].as_slice()[..run * m];
                let attributed = e_prev
                    .chunks_exact(m)
                    .zip(predicted.as_slice()[..run * m].chunks_exact(m))
                    .fold(0.0, |a: f64, (e, p)| a.max((e[0] - p[0] * g).abs()));
                now > (1.0 + s.growth) * before && attributed > (1.0 + s.growth) * before
            });
            // A disturbance says nothing about the gain: identify only from the other changes.
            for (c, raw) in raw.iter().enumerate() {
                let Some(raw) = *raw else { continue };
                if c == 0 && cause == ChangeCause::Disturbance {
                    continue;
                }
                if c == 0 {
                    let against = raw <= 0.0
                        && grew
                        && cause == ChangeCause::Mismatch
                        && raw >= -s.gain_range.1;
                    // a return from a wrong step (raw <= 0 again, the error shrinking) neither
                    // counts nor clears; a change along the model's direction clears
                    reversals = if against {
                        reversals + 1
                    } else if raw > 0.0 {
                        0
                    } else {
                        reversals
                    };
                }
                gain[c] = if raw <= 0.0 {
                    if c == 0 && reversals >= REVERSAL_EVIDENCE {
                        // the moment answered against the model's direction and grew, step
                        // after step: no step along it is safe
                        raw
                    } else {
                        // once (a disturbance may coincide with a step) or without growth a
                        // sign against the model is not evidence enough
                        continue;
                    }
                } else {
                    let raw = raw.clamp(s.gain_range.0, s.gain_range.1);
                    if identified[c] && gain[c] > 0.0 {
                        raw.max(0.5 * (gain[c] + raw))
                    } else {
                        raw
                    }
                };
                identified[c] = true;
            }
            // Back-off and recovery.
            alarm = false;
            if g0.is_some() {
                let returned = h[..j].iter().any(|c| c.input == h[j].input);
                if grew {
                    b = (b * s.backoff).max(s.min_scale);
                    backoffs += 1;
                    alarm = true;
                } else if now < (1.0 - s.growth) * before && !returned {
                    b = (b * s.recovery).min(1.0);
                }
            }
        }
        Ok(SupervisorReport {
            gain,
            identified,
            backoff_scale: b,
            step_scale: Vec::new(),
            backoffs,
            alarm,
            cause,
            best_cycle: best,
        })
    }
}

impl LearningLaw for LearningSupervisor {
    fn kind(&self) -> LawName {
        self.inner.kind()
    }

    fn supervision(&self) -> Option<&SupervisorReport> {
        self.last.as_ref()
    }

    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError> {
        let start = Instant::now();
        let mut report = self.assess(ctx)?;
        // After a disturbance the earlier cycles show a plant state that no longer holds
        // (the foot was put down elsewhere): the law learns from the last cycle alone, so an
        // identifying law (AOILC) does not read the step as model uncertainty and stall.
        let inner_ctx = if report.cause == ChangeCause::Disturbance {
            StepContext {
                history: &ctx.history[ctx.history.len() - 1..],
                ..*ctx
            }
        } else {
            *ctx
        };
        let mut outcome = self.inner.next_input(&inner_ctx)?;
        let last = &ctx.last()?.input;
        let (l, m) = (ctx.system.inputs(), ctx.system.outputs());
        let du = &outcome.input - last;
        let q = ctx.system.apply(&du);
        let e = ctx.error(0).ok_or(LawError::EmptyHistory)?;
        let s = &self.settings;
        let length = |c: usize| {
            let qq = dot_c(&q, &q, m, c);
            let best = if report.gain[c] <= 0.0 {
                0.0
            } else if qq > 0.0 {
                dot_c(&e, &q, m, c) / (report.gain[c] * qq)
            } else {
                1.0
            };
            report.backoff_scale * (s.margin * best).clamp(0.0, 1.0)
        };
        report.step_scale = if l == m && report.identified.iter().all(|&i| i) {
            (0..l).map(length).collect()
        } else {
            vec![(0..m).map(length).fold(1.0, f64::min); l]
        };
        let mut u = outcome.input.clone();
        for (i, v) in u.iter_mut().enumerate() {
            *v = last[i] + report.step_scale[i % l] * du[i];
        }
        outcome.input = if report.alarm {
            // The moment grew: its input channel returns to the best input seen; the other
            // channels keep their supervised step where inputs pair with outputs (the best
            // cycle by M may have had the worst knee angle), else every channel returns.
            let best = &ctx.history[report.best_cycle].input;
            let back = if l == m {
                DVector::from_fn(u.len(), |i, _| if i % l == 0 { best[i] } else { u[i] })
            } else {
                best.clone()
            };
            project_onto_step_inputs(ctx.system, ctx.limits, &back)?
        } else {
            u
        };
        outcome.input = finish_input(ctx.limits, outcome.input);
        outcome.diagnostics.solve_seconds = start.elapsed().as_secs_f64();
        self.last = Some(report);
        Ok(outcome)
    }
}
