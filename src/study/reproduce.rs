//! The paper's study in one command: every law on every patient, the Fig. 5 table, cycles to
//! the criteria, and the Fig. 4 and Fig. 5 plots as SVG.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::plot::{line_panel, Axes, Line, PlotResult};

use super::simulate::{simulate, SimCycle};
use crate::law::{LawConfig, LawName};
use crate::plant::{KneeType, SimulationOptions};
use crate::signal::deinterleave;

/// What `reproduce` runs.
#[derive(Debug, Clone)]
pub struct ReproduceOptions {
    /// Cycles per run.
    pub cycles: usize,
    /// Output directory.
    pub out: PathBuf,
    /// Seed of the patients' noise and variation (tables and plots).
    pub seed: u64,
    /// Seeds `seed..seed + seeds` for the steady-state figures (`steady.csv`).
    pub seeds: u64,
}

/// A law of the study: name and configuration.
pub type StudyLaw = (LawName, LawConfig);

/// The laws of the study: every law of the registry (the paper's five plus the variant
/// AOILC-N) with the paper's parameters.
pub fn study_laws() -> Vec<StudyLaw> {
    LawName::ALL
        .into_iter()
        .map(|name| (name, LawConfig::paper(name)))
        .collect()
}

/// The patients of the study.
pub const PATIENTS: [(&str, KneeType); 3] = [
    ("varus", KneeType::Varus),
    ("normal", KneeType::Normal),
    ("valgus", KneeType::Valgus),
];

/// All runs of the study.
#[derive(Debug, Clone)]
pub struct StudyResult {
    /// `(patient, law, cycles)` for every run with the first seed.
    pub runs: Vec<(String, String, Vec<SimCycle>)>,
    /// `(patient, law, stalled steps, steps, mean RMSE of M and of Theta over the last
    /// third of the cycles)`, over all seeds.
    pub steady: Vec<(String, String, usize, usize, f64, f64)>,
}

impl StudyResult {
    /// First cycle (1-based) with max |M| < 1 Nm.
    pub fn cycles_to_moment(run: &[SimCycle]) -> Option<usize> {
        run.iter()
            .find(|c| c.figures.max_abs_m < 1.0)
            .map(|c| c.cycle)
    }

    /// First cycle after which alpha changes by less than 0.01 deg RMS.
    pub fn cycles_to_convergence(run: &[SimCycle]) -> Option<usize> {
        run.iter()
            .find(|c| c.rms_alpha_change < 0.01)
            .map(|c| c.cycle)
    }

    /// The Fig. 5 table as CSV: one row per cycle, RMSE of M and Theta per patient and law.
    pub fn table_csv(&self) -> String {
        let mut s = String::from("cycle");
        for (p, l, _) in &self.runs {
            let _ = write!(s, ",{p}/{l}/rmse_m,{p}/{l}/rmse_theta");
        }
        s.push('\n');
        let n = self.runs.first().map_or(0, |r| r.2.len());
        for k in 0..n {
            let _ = write!(s, "{}", k + 1);
            for (_, _, run) in &self.runs {
                let f = run[k].figures;
                let _ = write!(s, ",{:.4},{:.4}", f.rmse_m, f.rmse_theta);
            }
            s.push('\n');
        }
        s
    }

    /// Cycles to the moment criterion and to convergence, plus the last cycle's errors.
    pub fn summary_csv(&self) -> String {
        let mut s = String::from(
            "patient,law,first_max_abs_m,first_max_abs_theta_error,cycles_to_moment_criterion,cycles_to_convergence,last_rmse_m,last_max_abs_m,last_rmse_theta\n",
        );
        let opt = |v: Option<usize>| v.map_or("never".to_string(), |c| c.to_string());
        for (p, l, run) in &self.runs {
            let (first, last) = (&run[0].figures, &run[run.len() - 1].figures);
            let _ = writeln!(
                s,
                "{p},{l},{:.2},{:.2},{},{},{:.3},{:.3},{:.3}",
                first.max_abs_m,
                first.max_abs_theta_error,
                opt(Self::cycles_to_moment(run)),
                opt(Self::cycles_to_convergence(run)),
                last.rmse_m,
                last.max_abs_m,
                last.rmse_theta
            );
        }
        s
    }

    /// Steady-state figures as CSV.
    pub fn steady_csv(&self) -> String {
        let mut s = String::from(
            "patient,law,stalled_steps,steps,mean_rmse_m_last_third,mean_rmse_theta_last_third\n",
        );
        for (p, l, stalls, steps, m, t) in &self.steady {
            let _ = writeln!(s, "{p},{l},{stalls},{steps},{m:.4},{t:.3}");
        }
        s
    }

    /// The Fig. 5 table as text (RMSE of M [Nm] per cycle), one block per patient.
    pub fn table_text(&self) -> String {
        let mut s = String::new();
        for (patient, _) in PATIENTS {
            let runs: Vec<_> = self.runs.iter().filter(|r| r.0 == patient).collect();
            let _ = write!(s, "RMSE of M [Nm], {patient}\ncycle");
            for r in &runs {
                let _ = write!(s, " {:>8}", r.1);
            }
            s.push('\n');
            let n = runs.first().map_or(0, |r| r.2.len());
            for k in 0..n {
                let _ = write!(s, "{:>5}", k + 1);
                for r in &runs {
                    let _ = write!(s, " {:>8.3}", r.2[k].figures.rmse_m);
                }
                s.push('\n');
            }
            s.push('\n');
        }
        s
    }
}

/// Runs the study, writes `fig5.csv`, `summary.csv`, `steady.csv`, `fig4.svg`, `fig5.svg` into the output
/// directory; `progress(done, total)` is called after every run.
pub fn reproduce(
    opts: &ReproduceOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<StudyResult, String> {
    std::fs::create_dir_all(&opts.out).map_err(|e| format!("{}: {e}", opts.out.display()))?;
    let laws = study_laws();
    let total = laws.len() * PATIENTS.len();
    let mut runs = Vec::with_capacity(total);
    let mut steady = Vec::with_capacity(total);
    for (patient, knee) in PATIENTS {
        for (name, law) in &laws {
            let (mut stalls, mut steps, mut m, mut t) = (0, 0, 0.0, 0.0);
            for seed in opts.seed..opts.seed + opts.seeds.max(1) {
                let sim = SimulationOptions {
                    seed,
                    ..SimulationOptions::default()
                };
                let run = simulate(law, knee, opts.cycles, sim)
                    .map_err(|e| format!("{patient}/{name}: {e}"))?;
                let tail = &run[run.len() - (run.len() / 3).max(1)..];
                stalls += run
                    .iter()
                    .filter(|c| c.status == crate::law::StepStatus::Stalled)
                    .count();
                steps += run.len();
                m += tail.iter().map(|c| c.figures.rmse_m).sum::<f64>() / tail.len() as f64;
                t += tail.iter().map(|c| c.figures.rmse_theta).sum::<f64>() / tail.len() as f64;
                if seed == opts.seed {
                    runs.push((patient.to_string(), name.to_string(), run));
                }
            }
            let n = opts.seeds.max(1) as f64;
            steady.push((
                patient.to_string(),
                name.to_string(),
                stalls,
                steps,
                m / n,
                t / n,
            ));
            progress(runs.len(), total);
        }
    }
    let result = StudyResult { runs, steady };
    let write = |name: &str, text: String| -> Result<(), String> {
        std::fs::write(opts.out.join(name), text).map_err(|e| format!("{name}: {e}"))
    };
    write("fig5.csv", result.table_csv())?;
    write("summary.csv", result.summary_csv())?;
    write("steady.csv", result.steady_csv())?;
    plot_fig4(&result, &opts.out.join("fig4.svg")).map_err(|e| format!("fig4.svg: {e}"))?;
    plot_fig5(&result, &opts.out.join("fig5.svg")).map_err(|e| format!("fig5.svg: {e}"))?;
    Ok(result)
}

/// Points `(k ts, v_k)` of a sampled signal.
fn over_time(v: &[f64], ts: f64) -> Vec<(f64, f64)> {
    v.iter()
        .enumerate()
        .map(|(k, y)| (k as f64 * ts, *y))
        .collect()
}

/// Fig. 4: M, alpha, Theta with reference, y over time for cycles 1, 3, 5 and 10 of AOILC on
/// the normal knee.
fn plot_fig4(result: &StudyResult, path: &Path) -> PlotResult {
    let Some((_, _, run)) = result
        .runs
        .iter()
        .find(|r| r.0 == "normal" && r.1 == LawName::Aoilc.as_str())
    else {
        return Ok(());
    };
    let cycles: Vec<usize> = [1, 3, 5, 10]
        .into_iter()
        .filter(|&c| c <= run.len())
        .collect();
    let root = SVGBackend::new(path, (1100, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled("Fig. 4: AOILC, normal knee", ("sans-serif", 22))?;
    let panels = root.split_evenly((2, 2));
    let ts = 0.1;
    // (title, y label, is output, channel)
    let specs = [
        ("knee adduction moment", "M [Nm]", true, 0),
        ("plate tilt", "alpha [deg]", false, 0),
        ("knee angle", "Theta [deg]", true, 1),
        ("plate position", "y [m]", false, 1),
    ];
    for (panel, (title, ylabel, is_output, ch)) in panels.iter().zip(specs) {
        let mut lines: Vec<Line> = cycles
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                let v = if is_output {
                    &run[c - 1].output
                } else {
                    &run[c - 1].input
                };
                Line::nth(
                    i,
                    format!("cycle {c}"),
                    over_time(&deinterleave(v, 2)[ch], ts),
                )
            })
            .collect();
        if is_output && ch == 1 {
            lines.push(
                Line::nth(
                    lines.len(),
                    "reference".into(),
                    over_time(&crate::reference::paper_theta(71, ts), ts),
                )
                .pen(BLACK, 1),
            );
        }
        let all: Vec<f64> = lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.1))
            .collect();
        let (lo, hi) = bounds(&all);
        let axes = Axes {
            x_desc: "t [s]",
            y_desc: ylabel,
            x: 0.0..7.0,
            integer_x: false,
        };
        line_panel(panel, title, axes, lo..hi, lines)?;
    }
    root.present()?;
    Ok(())
}

/// Fig. 5: RMSE of M over the cycles, one panel per patient, one line per law.
fn plot_fig5(result: &StudyResult, path: &Path) -> PlotResult {
    let root = SVGBackend::new(path, (900, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        "Fig. 5: RMSE of the knee adduction moment",
        ("sans-serif", 22),
    )?;
    let panels = root.split_evenly((3, 1));
    for (panel, (patient, _)) in panels.iter().zip(PATIENTS) {
        let lines: Vec<Line> = result
            .runs
            .iter()
            .filter(|r| r.0 == patient)
            .enumerate()
            .map(|(i, r)| {
                let rmse = r.2.iter().map(|c| (c.cycle as f64, c.figures.rmse_m));
                Line::nth(i, r.1.clone(), rmse.collect())
            })
            .collect();
        let n = lines.first().map_or(1, |l| l.points.len()).max(2);
        let values = lines.iter().flat_map(|l| l.points.iter().map(|p| p.1));
        let positive: Vec<f64> = values.filter(|v| *v > 0.0 && v.is_finite()).collect();
        // a log scale over whole decades: the fast and the slow laws stay readable together,
        // and its ticks fall on round values
        let lo = positive.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = positive.iter().copied().fold(0.0_f64, f64::max);
        let (lo, hi) = if positive.is_empty() {
            (1e-3, 1.0)
        } else {
            let (lo, hi) = (lo.log10().floor(), hi.log10().ceil());
            // a little below the lowest decade, whose tick would sit on the axis unlabelled
            (0.7 * 10f64.powf(lo), 10f64.powf(hi.max(lo + 1.0)))
        };
        let caption = format!("{patient} knee");
        let axes = Axes {
            x_desc: "cycle",
            y_desc: "RMSE of M [Nm] (log scale)",
            x: 1.0..n as f64,
            integer_x: true,
        };
        line_panel(panel, &caption, axes, (lo..hi).log_scale(), lines)?;
    }
    root.present()?;
    Ok(())
}

fn bounds(v: &[f64]) -> (f64, f64) {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}
