//! Progress reporting for long work: an indicatif bar on a terminal, plain lines otherwise
//! (indicatif draws nothing when stderr is not a TTY), silence for library callers.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Work that takes less than this prints no plain progress lines.
const QUIET_FOR: Duration = Duration::from_secs(1);

/// A progress reporter; cheap to share between threads.
pub struct Progress {
    mode: Mode,
    label: String,
    total: u64,
    done: AtomicU64,
    /// Next tenth (1..=10) at which a plain line is due.
    next_tenth: AtomicU64,
    start: Instant,
}

enum Mode {
    Hidden,
    Bar(ProgressBar),
    Lines,
}

impl Progress {
    /// A reporter for `total` steps of `label`: a bar if stderr is a terminal, else plain lines.
    pub fn new(label: &str, total: u64) -> Progress {
        let mode = if std::io::stderr().is_terminal() {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {elapsed}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            bar.set_message(label.to_string());
            Mode::Bar(bar)
        } else {
            Mode::Lines
        };
        Progress::with_mode(mode, label, total)
    }

    /// A reporter that reports nothing.
    pub fn hidden() -> Progress {
        Progress::with_mode(Mode::Hidden, "", 0)
    }

    fn with_mode(mode: Mode, label: &str, total: u64) -> Progress {
        Progress {
            mode,
            label: label.to_string(),
            total,
            done: AtomicU64::new(0),
            next_tenth: AtomicU64::new(1),
            start: Instant::now(),
        }
    }

    /// Record `n` more finished steps.
    pub fn inc(&self, n: u64) {
        let done = self.done.fetch_add(n, Ordering::Relaxed) + n;
        match &self.mode {
            Mode::Hidden => {}
            Mode::Bar(bar) => bar.inc(n),
            Mode::Lines => {
                let tenth = (done * 10).checked_div(self.total).unwrap_or(10);
                let due = self.next_tenth.load(Ordering::Relaxed);
                if tenth >= due
                    && self.next_tenth.compare_exchange(due, tenth + 1, Ordering::Relaxed, Ordering::Relaxed).is_ok()
                    && self.start.elapsed() >= QUIET_FOR
                {
                    eprintln!("{}: {done}/{} ({}%)", self.label, self.total, tenth * 10);
                }
            }
        }
    }

    /// Run `f` (which prints) with the bar out of the way.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.mode {
            Mode::Bar(bar) => bar.suspend(f),
            _ => f(),
        }
    }

    /// Remove the bar from the terminal.
    pub fn finish(&self) {
        if let Mode::Bar(bar) = &self.mode {
            bar.finish_and_clear();
        }
    }
}
