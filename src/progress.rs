//! Progress of long work (`record`, `train`, `eval`, `bench-data`): the command makes one
//! [`Progress`] for its stderr, the library opens a [`Stage`] per piece of work with its
//! number of units (episodes, K values, L-BFGS iterations, hidden sizes) and reports each
//! unit done with [`Stage::inc`], from any thread (rayon workers included). Library
//! signatures name only these two types, never indicatif's.
//!
//! Three ways to show it, chosen once by the command ([`Progress::for_stderr`], from
//! `--quiet` and `--plain-progress`):
//! - **quiet** (`--quiet`, and every library caller that wants none): nothing; every call
//!   returns at once and formats nothing.
//! - **bar** (stderr is a terminal): an indicatif bar per stage with position/total,
//!   percentage, elapsed time, ETA and the stage's message, redrawn at most 20 times a
//!   second.
//! - **lines** (stderr is not a terminal: CI, `make models` logs): one plain line each time
//!   the stage passes a further 10 % of its units (at most one a second), or after 10 s
//!   without a line if a unit was done since, and a last line when a stage ends short of its
//!   total (an L-BFGS run that converged early); never a carriage return. Also on a
//!   terminal with `--plain-progress`, for jobs that share one (`make -j2 models`), whose
//!   bars would overwrite each other.
//!
//! Progress only observes: nothing here draws a random number or orders work, so results are
//! the same bytes with and without it (tested in `tests/progress.rs`).

use std::fmt::Display;
use std::io::Write;
use std::sync::{Arc, Mutex};

use crate::clock::{Clock, MonotonicClock};

/// When the lines mode prints: at every `step_percent` of a stage's units but not within
/// `min_gap_s` of the previous line (the last unit always prints), and after `every_s`
/// seconds without a line when a unit was done since.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineRate {
    pub step_percent: u64,
    pub min_gap_s: f64,
    pub every_s: f64,
}

impl Default for LineRate {
    /// 10 % steps: at most ten lines a stage from the steps; 1 s apart at least, so a SEDS
    /// fit of 1.2 s prints two lines, not ten; 10 s: a line at least every 10 s while units
    /// finish, so the ETA of a slow stage (6 evaluation episodes of 300 simulated s, ≈ 20 s
    /// each on the 2-core machine) stays current in a log.
    fn default() -> Self {
        Self {
            step_percent: 10,
            min_gap_s: 1.0,
            every_s: 10.0,
        }
    }
}

/// What a command shows of its progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Show {
    /// Nothing (`--quiet`).
    Nothing,
    /// A bar if stderr is a terminal, else lines.
    Auto,
    /// Lines, terminal or not (`--plain-progress`).
    Lines,
}

/// Where a command's progress goes; cheap to clone, shared by every stage it opens.
#[derive(Clone)]
pub struct Progress {
    /// Names the command in every line and bar (`record corridor`), so the interleaved
    /// lines of `make -j2` say whose they are.
    label: Arc<str>,
    mode: Mode,
}

#[derive(Clone)]
enum Mode {
    Quiet,
    Bar,
    Lines(Arc<LineSink>),
}

/// The writer and clock of the lines mode.
struct LineSink {
    out: Mutex<Box<dyn Write + Send>>,
    clock: Arc<dyn Clock>,
    rate: LineRate,
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mode = match self.mode {
            Mode::Quiet => "quiet",
            Mode::Bar => "bar",
            Mode::Lines(_) => "lines",
        };
        write!(f, "Progress({:?}, {mode})", self.label)
    }
}

impl Progress {
    /// Shows nothing.
    pub fn quiet() -> Self {
        Self {
            label: Arc::from(""),
            mode: Mode::Quiet,
        }
    }

    /// A command's progress on stderr as `show` says, the lines at [`LineRate::default`].
    pub fn for_stderr(label: &str, show: Show) -> Self {
        use std::io::IsTerminal;
        if show == Show::Nothing {
            Self::quiet()
        } else if show == Show::Auto && std::io::stderr().is_terminal() {
            Self {
                label: Arc::from(label),
                mode: Mode::Bar,
            }
        } else {
            Self::lines(
                label,
                Box::new(std::io::stderr()),
                Arc::new(MonotonicClock::new()),
                LineRate::default(),
            )
        }
    }

    /// Plain lines to `out` at `rate`, timed by `clock`.
    pub fn lines(
        label: &str,
        out: Box<dyn Write + Send>,
        clock: Arc<dyn Clock>,
        rate: LineRate,
    ) -> Self {
        Self {
            label: Arc::from(label),
            mode: Mode::Lines(Arc::new(LineSink {
                out: Mutex::new(out),
                clock,
                rate,
            })),
        }
    }

    pub fn is_quiet(&self) -> bool {
        matches!(self.mode, Mode::Quiet)
    }

    /// Opens a stage of `total` units, e.g. `stage("episodes", 20)`; it ends when dropped
    /// (or at [`Stage::finish`]).
    pub fn stage(&self, what: &str, total: u64) -> Stage {
        let name = if self.label.is_empty() {
            what.to_string()
        } else {
            format!("{}: {what}", self.label)
        };
        let inner = match &self.mode {
            Mode::Quiet => StageInner::Quiet,
            Mode::Bar => StageInner::Bar(bar(name, total)),
            Mode::Lines(sink) => {
                let started_s = sink.clock.now_s();
                StageInner::Lines {
                    sink: sink.clone(),
                    state: Mutex::new(LineState {
                        name,
                        total,
                        position: 0,
                        started_s,
                        last_line_s: started_s,
                        next_percent: sink.rate.step_percent.max(1),
                        printed_position: None,
                        message: String::new(),
                        finished: false,
                    }),
                }
            }
        };
        Stage { inner }
    }
}

/// The bar of one stage, drawn on stderr.
fn bar(name: String, total: u64) -> indicatif::ProgressBar {
    let style = indicatif::ProgressStyle::with_template(
        // `wide_msg` takes what the terminal's width leaves and is cut to it, so the bar
        // stays one line (a wrapped bar redraws as two at every update).
        "{prefix} [{bar:20}] {pos}/{len} {percent}% {elapsed}, ETA {eta} {wide_msg}",
    )
    .expect("the template is valid")
    .progress_chars("=> ");
    indicatif::ProgressBar::with_draw_target(
        Some(total),
        indicatif::ProgressDrawTarget::stderr_with_hz(20),
    )
    .with_style(style)
    .with_prefix(name)
}

/// One piece of long work with a known number of units. `Sync`: rayon workers report
/// through a shared reference.
pub struct Stage {
    inner: StageInner,
}

enum StageInner {
    Quiet,
    Bar(indicatif::ProgressBar),
    Lines {
        sink: Arc<LineSink>,
        state: Mutex<LineState>,
    },
}

struct LineState {
    name: String,
    total: u64,
    position: u64,
    started_s: f64,
    last_line_s: f64,
    /// The percentage at which the next step line is due.
    next_percent: u64,
    /// The position of the last line printed.
    printed_position: Option<u64>,
    message: String,
    finished: bool,
}

impl LineState {
    /// Whole percent done; a stage of no units is done.
    fn percent(&self) -> u64 {
        (self.position.min(self.total) * 100)
            .checked_div(self.total)
            .unwrap_or(100)
    }

    /// The line for the current state; `short` for the last line of a stage that ended
    /// short of its total.
    fn line(&self, now_s: f64, short: bool) -> String {
        let elapsed_s = now_s - self.started_s;
        let mut line = format!("{} {}/{}", self.name, self.position, self.total);
        if short {
            line.push_str(&format!(", ended after {}", seconds(elapsed_s)));
        } else {
            line.push_str(&format!(
                " ({} %), {} elapsed",
                self.percent(),
                seconds(elapsed_s)
            ));
            if self.position > 0 && self.position < self.total {
                let eta_s = elapsed_s * (self.total - self.position) as f64 / self.position as f64;
                line.push_str(&format!(", ETA {}", seconds(eta_s)));
            }
        }
        if !self.message.is_empty() {
            line.push_str(", ");
            line.push_str(&self.message);
        }
        line.push('\n');
        line
    }
}

/// `42 s`, `3 min 05 s`: whole seconds, as a log reader wants them.
fn seconds(s: f64) -> String {
    let whole = s.max(0.0).round() as u64;
    if whole < 60 {
        format!("{whole} s")
    } else {
        format!("{} min {:02} s", whole / 60, whole % 60)
    }
}

impl Stage {
    /// A stage that shows nothing (for library callers without a command around them).
    pub fn quiet() -> Self {
        Self {
            inner: StageInner::Quiet,
        }
    }

    /// `units` more units done.
    pub fn inc(&self, units: u64) {
        match &self.inner {
            StageInner::Quiet => {}
            StageInner::Bar(b) => b.inc(units),
            StageInner::Lines { sink, state } => {
                let mut s = lock(state);
                s.position += units;
                let now_s = sink.clock.now_s();
                let percent = s.percent();
                let since_s = now_s - s.last_line_s;
                let last_unit = s.position >= s.total;
                let step_due =
                    percent >= s.next_percent && (since_s >= sink.rate.min_gap_s || last_unit);
                let time_due = since_s >= sink.rate.every_s;
                if step_due || time_due {
                    let step = sink.rate.step_percent.max(1);
                    s.next_percent = (percent / step + 1) * step;
                    s.last_line_s = now_s;
                    s.printed_position = Some(s.position);
                    write_line(sink, &s.line(now_s, false));
                }
            }
        }
    }

    /// What the stage is at (`K = 3`, `hidden 4: test NMSE 0.23`): the bar shows it, the
    /// next line carries it. Formatted only when the stage shows something.
    pub fn set_message(&self, message: impl Display) {
        match &self.inner {
            StageInner::Quiet => {}
            StageInner::Bar(b) => b.set_message(message.to_string()),
            StageInner::Lines { state, .. } => {
                let mut s = lock(state);
                s.message.clear();
                use std::fmt::Write as _;
                let _ = write!(s.message, "{message}");
            }
        }
    }

    /// Ends the stage (dropping it does the same): the bar stays at its last position; the
    /// lines mode prints a last line if the last one printed was not at this position
    /// (`… 412/2000, ended after 3 s` for a stage that ended short of its total).
    pub fn finish(self) {}

    fn end(&mut self) {
        match &self.inner {
            StageInner::Quiet => {}
            StageInner::Bar(b) => b.abandon(),
            StageInner::Lines { sink, state } => {
                let mut s = lock(state);
                if s.finished {
                    return;
                }
                s.finished = true;
                if s.printed_position != Some(s.position) {
                    let now_s = sink.clock.now_s();
                    let short = s.position < s.total;
                    write_line(sink, &s.line(now_s, short));
                }
            }
        }
    }
}

impl Drop for Stage {
    fn drop(&mut self) {
        self.end();
    }
}

/// A poisoned lock only means a reporting thread panicked mid-update; the counts are
/// still whole numbers, so go on with them.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// One whole line at a time, so lines of parallel stages never interleave mid-line. A
/// failed write (stderr closed) is dropped: progress must not fail the work.
fn write_line(sink: &LineSink, line: &str) {
    let mut out = lock(&sink.out);
    let _ = out.write_all(line.as_bytes());
    let _ = out.flush();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;

    /// A writer whose bytes the test reads back.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Shared {
        fn text(&self) -> String {
            String::from_utf8(self.0.lock().unwrap().clone()).unwrap()
        }
    }

    fn lines_progress(clock: &SimClock, rate: LineRate) -> (Progress, Shared) {
        let out = Shared::default();
        let p = Progress::lines("test", Box::new(out.clone()), Arc::new(clock.clone()), rate);
        (p, out)
    }

    /// A line at every 10 % step however fast the units come.
    const EVERY_STEP: LineRate = LineRate {
        step_percent: 10,
        min_gap_s: 0.0,
        every_s: 10.0,
    };

    /// The percentage in a line `… N/T (P %) …`.
    fn percent_of(line: &str) -> u64 {
        let open = line.find(" (").expect("a percentage") + 2;
        let close = line[open..].find(" %)").expect("a percentage") + open;
        line[open..close].parse().unwrap()
    }

    /// 20 units one at a time, 1 s each: a line at every 10 % (2 units), 10 lines, the
    /// percentages 10, 20, …, 100, positions 2, 4, …, 20, and the ETA from the closed form
    /// elapsed · (total − done) / done = 1 s per unit left.
    #[test]
    fn lines_come_at_every_tenth_of_the_units() {
        let clock = SimClock::new();
        let rate = LineRate {
            step_percent: 10,
            min_gap_s: 1.0,
            every_s: 1e9,
        };
        let (p, out) = lines_progress(&clock, rate);
        let stage = p.stage("episodes", 20);
        for _ in 0..20 {
            clock.advance(1.0);
            stage.inc(1);
        }
        stage.finish();
        let text = out.text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 10, "{text}");
        for (i, line) in lines.iter().enumerate() {
            let done = 2 * (i + 1);
            assert!(
                line.starts_with(&format!("test: episodes {done}/20 (")),
                "{line}"
            );
            assert_eq!(percent_of(line), 10 * (i as u64 + 1), "{line}");
            assert!(line.contains(&format!("{done} s elapsed")), "{line}");
            if done < 20 {
                assert!(line.ends_with(&format!("ETA {} s", 20 - done)), "{line}");
            }
        }
        assert!(!text.contains('\r'));
    }

    /// Uneven jumps print one line per jump past a step, percentages never repeat or fall,
    /// and the last unit always prints 100 %.
    #[test]
    fn percentages_are_monotone_for_uneven_steps() {
        let clock = SimClock::new();
        let (p, out) = lines_progress(&clock, EVERY_STEP);
        let stage = p.stage("iterations", 7);
        for units in [3, 1, 1, 2] {
            stage.inc(units);
        }
        drop(stage);
        let percents: Vec<u64> = out.text().lines().map(percent_of).collect();
        // 3/7 = 42 %, 4/7 = 57 %, 5/7 = 71 %, 7/7 = 100 %.
        assert_eq!(percents, [42, 57, 71, 100]);
    }

    /// Fast units: the default rate keeps lines 1 s apart, and the last unit still prints.
    /// 20 units 0.25 s apart: a step is due every 0.5 s, a line every 1 s (4 units), so 5
    /// lines at 20, 40, 60, 80 and 100 %.
    #[test]
    fn fast_steps_are_at_least_the_minimum_gap_apart() {
        let clock = SimClock::new();
        let (p, out) = lines_progress(&clock, LineRate::default());
        let stage = p.stage("frames", 20);
        for _ in 0..20 {
            clock.advance(0.25);
            stage.inc(1);
        }
        drop(stage);
        let percents: Vec<u64> = out.text().lines().map(percent_of).collect();
        assert_eq!(percents, [20, 40, 60, 80, 100]);
    }

    /// Without a step crossed, a line still comes once `every_s` passed since the last.
    #[test]
    fn a_slow_stage_prints_at_the_time_interval() {
        let clock = SimClock::new();
        let rate = LineRate {
            step_percent: 50,
            min_gap_s: 1.0,
            every_s: 10.0,
        };
        let (p, out) = lines_progress(&clock, rate);
        let stage = p.stage("iterations", 100);
        // 30 units, 4 s apart: lines at 12 s (3 units), 24 s, 36 s, 48 s, 60 s, 72 s…
        for _ in 0..30 {
            clock.advance(4.0);
            stage.inc(1);
        }
        let text = out.text();
        let positions: Vec<&str> = text
            .lines()
            .map(|l| l.split_whitespace().nth(2).unwrap())
            .collect();
        assert_eq!(
            positions,
            [
                "3/100", "6/100", "9/100", "12/100", "15/100", "18/100", "21/100", "24/100",
                "27/100", "30/100"
            ]
        );
        // Ended at 30 of 100, which the last line already showed: no extra line.
        drop(stage);
        assert_eq!(out.text(), text);
    }

    /// A stage ending short of its total (converged) says so, once, with its position.
    #[test]
    fn an_early_end_prints_one_ended_line() {
        let clock = SimClock::new();
        let (p, out) = lines_progress(&clock, EVERY_STEP);
        let stage = p.stage("L-BFGS iterations", 2000);
        for _ in 0..412 {
            stage.inc(1);
        }
        clock.advance(75.0);
        stage.set_message(format_args!("objective {:.1e}", 1.5e-3));
        stage.finish();
        let text = out.text();
        let last = text.lines().last().unwrap();
        assert_eq!(
            last,
            "test: L-BFGS iterations 412/2000, ended after 1 min 15 s, objective 1.5e-3"
        );
        assert_eq!(text.lines().count(), 3, "10 %, 20 %, ended: {text}");
    }

    /// 1000 units reported from a rayon pool of 3 threads: every unit counted once (the
    /// last line says 1000/1000 and 100 %), the percentages rise strictly, no line is torn.
    #[test]
    fn parallel_units_are_counted_once_each() {
        use rayon::prelude::*;
        let clock = SimClock::new();
        let (p, out) = lines_progress(&clock, EVERY_STEP);
        let stage = p.stage("units", 1000);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| (0..1000).into_par_iter().for_each(|_| stage.inc(1)));
        drop(stage);
        let text = out.text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 10, "{text}");
        assert!(
            lines[9].starts_with("test: units 1000/1000 (100 %)"),
            "{text}"
        );
        let percents: Vec<u64> = lines.iter().map(|l| percent_of(l)).collect();
        assert!(percents.windows(2).all(|w| w[0] < w[1]), "{percents:?}");
    }

    #[test]
    fn durations_read_in_whole_seconds_and_minutes() {
        assert_eq!(seconds(0.4), "0 s");
        assert_eq!(seconds(59.4), "59 s");
        assert_eq!(seconds(65.0), "1 min 05 s");
        assert_eq!(seconds(-3.0), "0 s");
    }
}
