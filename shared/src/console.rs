//! What a process shows of its progress: the periodic `progress:` lines, or a single progress bar redrawn in
//! place on a terminal (`--progress lines|bar|auto`).
//!
//! The design. The scripts pipe each process's stderr into the run's log file, so a process cannot tell from its
//! stderr whether a person is watching; the script can (`[[ -t 2 ]]`) and passes `--progress bar`. Then:
//!
//! - stderr carries exactly what it carries without a bar: every `progress:` line and every message, so the log
//!   files (and whatever parses them) do not change;
//! - the terminal (`/dev/tty`) gets the bar, redrawn with `\r` at most [`REDRAW_EVERY`], the messages (the bar
//!   is cleared, the message written, the bar drawn again below it) and the closing line, after the bar is
//!   cleared. The script then sends the process's stderr to the log only, so everything on the terminal comes
//!   from one writer in one order.
//!
//! `--progress auto` (for a direct launch) draws the bar on stderr when stderr is a terminal, without the
//! periodic lines (they would scroll the bar away), and is `lines` otherwise; `bar` with stderr a terminal is
//! the same. `lines`, the default, is the output of old: the lines on stderr and no bar. A `bar` without a
//! terminal to draw on (no `/dev/tty`) falls back to `lines`.
//!
//! One console per process ([`init`]); the functions below are callable from anywhere (messages from deep
//! inside the learner clear the bar first). The bar's width is the terminal's, else `$COLUMNS`, else 80
//! columns, asked at every redraw so that a resized terminal is followed. Asking the terminal takes a system
//! call this crate leaves to the process ([`TerminalWidth`], given to [`init`]).

use std::collections::VecDeque;
use std::fmt;
use std::fs::File;
use std::io::{IsTerminal, Write};
use std::os::fd::{AsFd, BorrowedFd};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The bar is redrawn at most this often (5 times a second).
pub const REDRAW_EVERY: Duration = Duration::from_millis(200);
/// Columns when neither the terminal nor `$COLUMNS` tells.
pub const DEFAULT_WIDTH: usize = 80;
/// The bar itself (between the brackets) is at most this wide, and is left out below [`MIN_BAR`].
const MAX_BAR: usize = 30;
const MIN_BAR: usize = 8;

/// How progress is shown (`--progress`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ProgressMode {
    /// The periodic `progress:` lines on stderr, no bar.
    #[default]
    Lines,
    /// A bar on the terminal; the lines still on stderr when stderr is not that terminal.
    Bar,
    /// `bar` when stderr is a terminal, `lines` otherwise.
    Auto,
}

impl fmt::Display for ProgressMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use clap::ValueEnum as _;
        let value = self.to_possible_value().expect("no mode is skipped");
        f.write_str(value.get_name())
    }
}

/// Where the bar is drawn.
struct Term {
    /// `/dev/tty`, or `None` for stderr itself.
    tty: Option<File>,
    /// The bar's text as last drawn, if it is on the screen.
    shown: Option<String>,
    last_draw: Option<Instant>,
}

impl Term {
    fn write(&mut self, text: &str) {
        let _ = match &mut self.tty {
            Some(f) => f.write_all(text.as_bytes()).and_then(|()| f.flush()),
            None => {
                let mut e = std::io::stderr().lock();
                e.write_all(text.as_bytes()).and_then(|()| e.flush())
            }
        };
    }

    /// The columns of the terminal the bar is drawn on, when it says.
    fn columns(&self, terminal_width: TerminalWidth) -> Option<usize> {
        match &self.tty {
            Some(f) => terminal_width(f.as_fd()),
            None => terminal_width(std::io::stderr().as_fd()),
        }
    }

    fn clear(&mut self) {
        if self.shown.take().is_some() {
            self.write("\r\x1b[K");
        }
    }
}

/// The columns of the terminal on a descriptor, None when it does not say.
pub type TerminalWidth = fn(BorrowedFd<'_>) -> Option<usize>;

struct Console {
    /// The periodic lines go to stderr (false only when the bar is drawn on stderr).
    lines_on_stderr: bool,
    term: Option<Term>,
    terminal_width: TerminalWidth,
}

static CONSOLE: Mutex<Console> = Mutex::new(Console {
    lines_on_stderr: true,
    term: None,
    terminal_width: |_| None,
});

fn console() -> std::sync::MutexGuard<'static, Console> {
    CONSOLE.lock().unwrap_or_else(|e| e.into_inner())
}

/// Sets how this process shows progress, and how it asks a terminal its width; returns what the mode resolved
/// to (`Lines` or `Bar`).
pub fn init(mode: ProgressMode, terminal_width: TerminalWidth) -> ProgressMode {
    let mut c = console();
    c.term = None;
    c.lines_on_stderr = true;
    c.terminal_width = terminal_width;
    let on_stderr = Term {
        tty: None,
        shown: None,
        last_draw: None,
    };
    match mode {
        ProgressMode::Lines => {}
        ProgressMode::Auto | ProgressMode::Bar if std::io::stderr().is_terminal() => {
            c.term = Some(on_stderr);
            c.lines_on_stderr = false;
        }
        ProgressMode::Auto => {}
        ProgressMode::Bar => {
            if let Ok(tty) = std::fs::OpenOptions::new().write(true).open("/dev/tty") {
                c.term = Some(Term {
                    tty: Some(tty),
                    ..on_stderr
                });
            }
        }
    }
    if c.term.is_some() {
        ProgressMode::Bar
    } else {
        ProgressMode::Lines
    }
}

/// True when a bar is drawn and a redraw is due (so that the caller computes its figures only then).
pub fn bar_due() -> bool {
    let c = console();
    c.term.as_ref().is_some_and(|t| {
        t.last_draw
            .is_none_or(|last| last.elapsed() >= REDRAW_EVERY)
    })
}

/// Redraws the bar: `fraction` of the work done (`None`: no bar, only the text) and its text. Does nothing
/// without a bar, or within [`REDRAW_EVERY`] of the last redraw.
pub fn bar(fraction: Option<f64>, text: &str) {
    if !bar_due() {
        return;
    }
    let mut c = console();
    let terminal_width = c.terminal_width;
    let Some(term) = c.term.as_mut() else {
        return;
    };
    let line = render(fraction, text, width(term.columns(terminal_width)));
    term.write(&format!("\r{line}\x1b[K"));
    term.shown = Some(line);
    term.last_draw = Some(Instant::now());
}

/// One line on stderr. A failed write is dropped: a process must not die of its diagnostics (a reader of its
/// stderr, such as a log filter, may be gone), and it would lose the checkpoint it was about to write.
fn to_stderr(text: &str) {
    let mut e = std::io::stderr().lock();
    let _ = writeln!(e, "{text}");
}

/// A periodic progress line: on stderr as always, except when the bar is drawn there instead.
pub fn line(text: &str) {
    let c = console();
    if c.lines_on_stderr {
        to_stderr(text);
    }
}

/// A line for the log and the person watching (a message, the closing progress line): on stderr, and on the
/// terminal of the bar when that is elsewhere; the bar, if shown, is drawn again below it.
pub fn message(text: &str) {
    let mut c = console();
    match c.term.as_mut() {
        None => to_stderr(text),
        Some(term) => {
            let shown = term.shown.take();
            if shown.is_some() {
                term.write("\r\x1b[K");
            }
            if term.tty.is_some() {
                to_stderr(text);
            }
            term.write(&format!("{text}\n"));
            if let Some(line) = shown {
                term.write(&line);
                term.shown = Some(line);
            }
        }
    }
}

/// Whether an error is, or was caused by, a write to a closed pipe (`sim-proc reward-grid | head`): a command
/// then ends quietly with exit 0, as ripgrep does, since whoever read its output has all it wanted.
pub fn is_broken_pipe(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut cause = Some(error);
    while let Some(e) = cause {
        if e
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
        {
            return true;
        }
        cause = e.source();
    }
    false
}

/// Clears the bar (at the end, before the closing lines); a later [`bar`] draws it again.
pub fn clear() {
    if let Some(term) = console().term.as_mut() {
        term.clear();
        term.last_draw = None;
    }
}

/// The terminal's columns when it says, else `$COLUMNS`, else [`DEFAULT_WIDTH`].
fn width(terminal: Option<usize>) -> usize {
    if let Some(columns) = terminal {
        return columns;
    }
    std::env::var("COLUMNS")
        .ok()
        .and_then(|c| c.trim().parse().ok())
        .filter(|&c: &usize| c > 0)
        .unwrap_or(DEFAULT_WIDTH)
}

/// One bar line of at most `width - 1` characters (the last column is left free, so that no terminal wraps):
/// `[=====>      ] text`, the bar as wide as the text leaves room for (at most 30), left out when too narrow,
/// and the text cut at the width.
pub fn render(fraction: Option<f64>, text: &str, width: usize) -> String {
    let room = width.saturating_sub(1);
    let text_len = text.chars().count();
    let mut out = String::new();
    if let Some(fraction) = fraction {
        let inner = room.saturating_sub(text_len + 3).min(MAX_BAR);
        if inner >= MIN_BAR {
            let fraction = if fraction.is_finite() {
                fraction.clamp(0.0, 1.0)
            } else {
                0.0
            };
            let filled = ((fraction * inner as f64).floor() as usize).min(inner);
            out.push('[');
            out.push_str(&"=".repeat(filled));
            if filled < inner {
                out.push('>');
                out.push_str(&" ".repeat(inner - filled - 1));
            }
            out.push_str("] ");
        }
    }
    let left = room.saturating_sub(out.chars().count());
    out.extend(text.chars().take(left));
    out
}

/// `45 000`: digits in groups of three.
pub fn grouped(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, d) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(' ');
        }
        out.push(d);
    }
    out
}

/// `3m 10s`, `1h 02m`, `12s`; `?` for no estimate.
pub fn eta(seconds: f64) -> String {
    if !seconds.is_finite() || seconds < 0.0 {
        return "?".into();
    }
    let s = seconds.round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, min, sec) => format!("{min}m {sec:02}s"),
        (h, min, _) => format!("{h}h {min:02}m"),
    }
}

/// The text of the training bar: `45 000 / 100 000 env steps  45 %  SR 87 %  312 steps/s  ETA 3m 10s`;
/// `success_rate` is `None` before the first episode.
pub fn training_text(
    steps: u64,
    total: u64,
    success_rate: Option<f64>,
    steps_per_s: f64,
) -> String {
    let sr = success_rate.map_or("-".into(), |s| format!("{:.0} %", 100.0 * s));
    format!(
        "{} / {} env steps  {} %  SR {sr}  {:.0} steps/s  ETA {}",
        grouped(steps),
        grouped(total),
        percent(steps, total),
        steps_per_s,
        remaining(total.saturating_sub(steps), steps_per_s)
    )
}

/// Redraws the training bar when one is due: `steps` of `total` env steps, the training window's success rate
/// (`None` before the first episode), the rate measured by `rate`. Both learner drivers draw it.
pub fn training_bar(rate: &mut Rate, steps: u64, total: u64, success_rate: Option<f64>) {
    if !bar_due() {
        return;
    }
    let steps_per_s = rate.update(steps);
    bar(
        Some(steps as f64 / total.max(1) as f64),
        &training_text(steps, total, success_rate, steps_per_s),
    );
}

/// What the evaluation bar says of the run under way.
pub struct EvalStatus<'a> {
    /// `(i) seen`.
    pub setting: &'a str,
    pub seed: u64,
    /// Index of the run (from 0) and the number of runs.
    pub run: usize,
    pub runs: usize,
    pub goals: usize,
    /// The run's goal limit, when it has one.
    pub max_goals: Option<usize>,
    pub success_rate: f64,
    /// Env steps of all runs done, and of the whole evaluation.
    pub steps: u64,
    pub total: u64,
    pub steps_per_s: f64,
}

/// The text of the evaluation bar:
/// `(i) seen seed 9527  run 1/11  goals 12  SR 83 %  1 200 / 22 000 steps  5 %  312 steps/s  ETA 1m 07s`.
pub fn eval_text(s: &EvalStatus) -> String {
    let goals = match s.max_goals {
        Some(max) => format!("{}/{max}", s.goals),
        None => s.goals.to_string(),
    };
    let sr = if s.goals == 0 {
        "-".into()
    } else {
        format!("{:.0} %", 100.0 * s.success_rate)
    };
    format!(
        "{} seed {}  run {}/{}  goals {goals}  SR {sr}  {} / {} steps  {} %  {:.0} steps/s  ETA {}",
        s.setting,
        s.seed,
        s.run + 1,
        s.runs,
        grouped(s.steps),
        grouped(s.total),
        percent(s.steps, s.total),
        s.steps_per_s,
        remaining(s.total.saturating_sub(s.steps), s.steps_per_s)
    )
}

fn percent(done: u64, total: u64) -> u64 {
    (100 * done.min(total)).checked_div(total).unwrap_or(100)
}

fn remaining(left: u64, per_s: f64) -> String {
    if left == 0 {
        "0s".into()
    } else if per_s > 0.0 {
        eta(left as f64 / per_s)
    } else {
        "?".into()
    }
}

/// A rate over the last [`Rate::WINDOW`] of a growing count (env steps), for the bar's steps/s and ETA.
#[derive(Debug, Default)]
pub struct Rate {
    samples: VecDeque<(Instant, u64)>,
}

impl Rate {
    pub const WINDOW: Duration = Duration::from_secs(10);

    pub fn new() -> Self {
        Self::default()
    }

    /// Notes the count now and returns the rate per second over the window (0 until two samples differ in time).
    pub fn update(&mut self, count: u64) -> f64 {
        self.update_at(Instant::now(), count)
    }

    pub fn update_at(&mut self, now: Instant, count: u64) -> f64 {
        // Keep one sample older than the window, so that the rate spans the whole window.
        while self.samples.len() >= 2 && now.duration_since(self.samples[1].0) >= Self::WINDOW {
            self.samples.pop_front();
        }
        self.samples.push_back((now, count));
        let (t0, c0) = self.samples[0];
        let dt = now.duration_since(t0).as_secs_f64();
        if dt > 0.0 {
            count.saturating_sub(c0) as f64 / dt
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_training_bar_reads_like_the_issue_asks() {
        let text = training_text(45_000, 100_000, Some(0.87), 312.4);
        assert_eq!(
            text,
            "45 000 / 100 000 env steps  45 %  SR 87 %  312 steps/s  ETA 2m 56s"
        );
        let line = render(Some(0.45), &text, 100);
        assert_eq!(
            line,
            "[=============>                ] 45 000 / 100 000 env steps  45 %  SR 87 %  312 steps/s  ETA 2m 56s"
        );
        assert_eq!(line.chars().count(), 99);
        assert_eq!(
            training_text(0, 3000, None, 0.0),
            "0 / 3 000 env steps  0 %  SR -  0 steps/s  ETA ?"
        );
        assert_eq!(
            training_text(3000, 3000, Some(1.0), 250.0),
            "3 000 / 3 000 env steps  100 %  SR 100 %  250 steps/s  ETA 0s"
        );
    }

    #[test]
    fn the_bar_fits_the_width_and_narrows_before_it_goes() {
        let text = "x".repeat(20);
        // 80 columns: at most 79 characters, the bar at its widest.
        let wide = render(Some(0.5), &text, 80);
        assert_eq!(
            wide,
            format!("[{}>{}] {text}", "=".repeat(15), " ".repeat(14))
        );
        // Narrower: the bar takes what the text leaves.
        let narrow = render(Some(0.5), &text, 35);
        assert_eq!(
            narrow,
            format!("[{}>{}] {text}", "=".repeat(5), " ".repeat(5))
        );
        assert_eq!(narrow.chars().count(), 34);
        // Too narrow for a bar: the text alone, cut at the width.
        assert_eq!(render(Some(0.5), &text, 25), text);
        assert_eq!(render(Some(0.5), &text, 11), "x".repeat(10));
        assert_eq!(render(Some(0.5), &text, 0), "");
        // Full, empty, out of range and no fraction.
        assert_eq!(
            render(Some(1.0), "t", 40),
            format!("[{}] t", "=".repeat(30))
        );
        assert_eq!(
            render(Some(0.0), "t", 40),
            format!("[>{}] t", " ".repeat(29))
        );
        assert_eq!(render(Some(7.0), "t", 40), render(Some(1.0), "t", 40));
        assert_eq!(render(Some(f64::NAN), "t", 40), render(Some(0.0), "t", 40));
        assert_eq!(render(None, "t", 40), "t");
    }

    #[test]
    fn numbers_and_durations() {
        assert_eq!(grouped(0), "0");
        assert_eq!(grouped(999), "999");
        assert_eq!(grouped(1000), "1 000");
        assert_eq!(grouped(45_000), "45 000");
        assert_eq!(grouped(1_234_567), "1 234 567");
        assert_eq!(eta(0.4), "0s");
        assert_eq!(eta(12.0), "12s");
        assert_eq!(eta(190.0), "3m 10s");
        assert_eq!(eta(3725.0), "1h 02m");
        assert_eq!(eta(f64::INFINITY), "?");
        assert_eq!(eta(-1.0), "?");
    }

    #[test]
    fn the_evaluation_bar_names_the_run() {
        let mut s = EvalStatus {
            setting: "(i) seen",
            seed: 9527,
            run: 0,
            runs: 11,
            goals: 12,
            max_goals: None,
            success_rate: 10.0 / 12.0,
            steps: 1200,
            total: 22_000,
            steps_per_s: 312.0,
        };
        assert_eq!(
            eval_text(&s),
            "(i) seen seed 9527  run 1/11  goals 12  SR 83 %  1 200 / 22 000 steps  5 %  312 steps/s  ETA 1m 07s"
        );
        s.goals = 0;
        s.max_goals = Some(20);
        assert!(
            eval_text(&s).contains("goals 0/20  SR -  "),
            "{}",
            eval_text(&s)
        );
    }

    #[test]
    fn the_rate_spans_its_window() {
        let t0 = Instant::now();
        let mut r = Rate::new();
        assert_eq!(r.update_at(t0, 0), 0.0);
        assert_eq!(r.update_at(t0 + Duration::from_secs(1), 100), 100.0);
        assert_eq!(r.update_at(t0 + Duration::from_secs(2), 300), 150.0);
        // 30 s later the first samples are gone: the rate is that of the last 10 s or so.
        for s in 3..=30 {
            r.update_at(t0 + Duration::from_secs(s), 300 + 10 * (s - 2));
        }
        let rate = r.update_at(t0 + Duration::from_secs(31), 590);
        assert!((rate - 10.0).abs() < 1e-9, "{rate}");
    }

    #[test]
    fn modes_parse_and_print() {
        use clap::ValueEnum as _;
        for m in [ProgressMode::Lines, ProgressMode::Bar, ProgressMode::Auto] {
            assert_eq!(ProgressMode::from_str(&m.to_string(), false), Ok(m));
        }
        assert_eq!(ProgressMode::Bar.to_string(), "bar");
        assert!(ProgressMode::from_str("tty", false).is_err());
        assert_eq!(ProgressMode::default(), ProgressMode::Lines);
    }
}
