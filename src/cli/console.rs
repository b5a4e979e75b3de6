//! The console of `rehab-ilc serve`: a compact live summary, one line per station, instead of a
//! line per cycle. On a terminal the lines are redrawn in place; otherwise (a log, systemd) a
//! station's line is printed when its state or alarm signal changes, and at most every
//! [`QUIET_PERIOD`] while it runs.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use rehab_ilc::protocol::{wire_name, LearningState, SessionHold, StatusMsg};

/// How often a station's line is printed at most, off a terminal, while nothing changes but
/// the cycle.
pub const QUIET_PERIOD: Duration = Duration::from_secs(10);

/// One station's summary: state (in the dashboard's words), cycle, last max |M|, robot,
/// alarms (how many are present, how many await acknowledgement, and the signal they give).
pub fn summary(s: &StatusMsg) -> String {
    let m = s
        .last
        .as_ref()
        .map_or("-".to_string(), |m| format!("{:.2} Nm", m.max_abs_m));
    let present = s.alarms.iter().filter(|a| a.active).count();
    let unacknowledged = s
        .alarms
        .iter()
        .filter(|a| a.acknowledged_by.is_none())
        .count();
    let alarms = if s.alarms.is_empty() {
        "no alarms".to_string()
    } else {
        let signal = s
            .alarm_signal
            .map_or(String::new(), |p| format!(", signal {}", wire_name(&p)));
        format!("alarms: {present} present, {unacknowledged} to acknowledge{signal}")
    };
    let hold = match s.hold {
        Some(SessionHold::Rest { .. }) => " (rest between sets)",
        Some(SessionHold::Complete) => " (prescription complete)",
        None => "",
    };
    format!(
        "{:>8}  {:<9} cycle {:>4}  max|M| {:>9}  robot {:<7}  {alarms}{hold}",
        s.station,
        state_word(s.state),
        s.cycle,
        m,
        if s.robot_online { "online" } else { "offline" },
    )
}

/// A station's state as the dashboard says it.
fn state_word(s: LearningState) -> &'static str {
    match s {
        LearningState::Learning => "adapting",
        LearningState::Converged => "stable",
        LearningState::Paused => "paused",
        LearningState::Halted => "halted",
        LearningState::Idle => "free",
    }
}

/// The live summary of every station.
pub struct Console {
    bars: Option<MultiProgress>,
}

impl Console {
    /// Redraws in place on a terminal, prints changes otherwise.
    pub fn new() -> Self {
        let bars = std::io::stdout()
            .is_terminal()
            .then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stdout()));
        Self { bars }
    }

    /// A line for one station.
    pub fn line(&self) -> StationLine {
        let bar = self.bars.as_ref().map(|m| {
            let bar = m.add(ProgressBar::new_spinner());
            if let Ok(style) = ProgressStyle::with_template("{msg}") {
                bar.set_style(style);
            }
            bar
        });
        StationLine { bar, printed: None }
    }
}

/// One station's line of the [`Console`].
pub struct StationLine {
    bar: Option<ProgressBar>,
    /// Off a terminal: when it was last printed, and the state and signal it showed.
    printed: Option<(Instant, String)>,
}

impl StationLine {
    /// Shows the station's new status.
    pub fn show(&mut self, s: &StatusMsg) {
        let text = summary(s);
        if let Some(bar) = &self.bar {
            bar.set_message(text);
            return;
        }
        let key = format!("{:?} {:?}", s.state, s.alarm_signal);
        let due = match &self.printed {
            None => true,
            Some((at, shown)) => *shown != key || at.elapsed() >= QUIET_PERIOD,
        };
        if due {
            println!("{text}");
            self.printed = Some((Instant::now(), key));
        }
    }
}
