//! Progress of long commands (`scan run`, `compare`, `stability`, `results`, and the long
//! benchmarks `bench walter`, `bench ward battery`/`score`, `bench device`, `bench soak`) on
//! stderr.
//!
//! On a terminal it is an indicatif bar with the count or percentage, the rate and the ETA,
//! redrawn in place. In a log (stderr not a terminal) it is a plain line at most every
//! [`PLAIN_EVERY`], plus the first and the last, so a CI log or `2> run.log` gets a readable
//! trace instead of a wall of redraws. `goniod --quiet ...` silences both; results and errors
//! are printed as usual.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Shortest interval between two plain progress lines.
pub const PLAIN_EVERY: Duration = Duration::from_secs(5);

static QUIET: AtomicBool = AtomicBool::new(false);

/// Silences every progress report of this process (`--quiet`).
pub fn set_quiet(q: bool) {
    QUIET.store(q, Ordering::Relaxed);
}

/// How progress is shown.
enum Sink {
    Quiet,
    Bar(ProgressBar),
    Plain(Mutex<Plain>),
}

struct Plain {
    last: Option<Instant>,
    last_line: String,
}

/// One long piece of work. Counts are samples, presets, ...; a fraction-only task uses a count
/// of 1000 and shows a percentage.
pub struct Progress {
    label: String,
    started: Instant,
    sink: Sink,
    unit: &'static str,
    /// The plain-mode ticker of a [`Progress::spinner`]: its stop flag and thread.
    ticker: Option<(std::sync::Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
}

/// Fraction tasks count in thousandths.
const PERMILLE: u64 = 1000;

const FRACTION_TEMPLATE: &str =
    "{prefix} [{elapsed_precise}] {wide_bar} {percent:>3}% eta {eta} {msg}";
const SPINNER_TEMPLATE: &str = "{prefix} {spinner} [{elapsed_precise}] {msg}";
const COUNT_TEMPLATE: &str =
    "{prefix} [{elapsed_precise}] {wide_bar} {human_pos}/{human_len} {per_sec} eta {eta} {msg}";

impl Progress {
    /// A task measured as a fraction in 0..=1 (`set_fraction`).
    pub fn fraction(label: &str) -> Progress {
        Self::make(label, PERMILLE, "", true)
    }

    /// A task of `total` items called `unit` (`set_count`).
    pub fn count(label: &str, total: u64, unit: &'static str) -> Progress {
        Self::make(label, total, unit, false)
    }

    fn make(label: &str, total: u64, unit: &'static str, percent: bool) -> Progress {
        let sink = if QUIET.load(Ordering::Relaxed) {
            Sink::Quiet
        } else if std::io::stderr().is_terminal() {
            let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            let template = if percent {
                FRACTION_TEMPLATE
            } else {
                COUNT_TEMPLATE
            };
            // The templates are constants; a bad one is a programming error caught by the
            // unit test, and the default style is a fine fallback.
            if let Ok(style) = ProgressStyle::with_template(template) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar.set_prefix(label.to_string());
            bar.enable_steady_tick(Duration::from_millis(250));
            Sink::Bar(bar)
        } else {
            Sink::Plain(Mutex::new(Plain {
                last: None,
                last_line: String::new(),
            }))
        };
        Progress {
            label: label.to_string(),
            started: Instant::now(),
            sink,
            unit,
            ticker: None,
        }
    }

    /// Work whose progress is not known, only that it goes on (`what`, e.g. "fits under
    /// perturbations"): a spinner with the elapsed time on a terminal, a line every
    /// [`PLAIN_EVERY`] in a log.
    pub fn spinner(label: &str, what: &str) -> Progress {
        let mut p = Self::make(label, 0, "", true);
        match &p.sink {
            Sink::Quiet => {}
            Sink::Bar(b) => {
                if let Ok(style) = ProgressStyle::with_template(SPINNER_TEMPLATE) {
                    b.set_style(style);
                }
                b.set_message(what.to_string());
            }
            Sink::Plain(_) => {
                let stop = std::sync::Arc::new(AtomicBool::new(false));
                let flag = stop.clone();
                let (label, what, started) = (label.to_string(), what.to_string(), p.started);
                let handle = std::thread::spawn(move || {
                    eprintln!("{label}: {what}");
                    let mut next = started + PLAIN_EVERY;
                    while !flag.load(Ordering::Relaxed) {
                        std::thread::sleep(Duration::from_millis(100));
                        if Instant::now() >= next {
                            eprintln!(
                                "{label}: {what}, {:.0} s so far",
                                started.elapsed().as_secs_f64()
                            );
                            next += PLAIN_EVERY;
                        }
                    }
                });
                p.ticker = Some((stop, handle));
            }
        }
        p
    }

    /// Progress of a fraction task, with the stage it is in.
    pub fn set_fraction(&self, f: f64, stage: &str) {
        let f = if f.is_finite() {
            f.clamp(0.0, 1.0)
        } else {
            0.0
        };
        match &self.sink {
            Sink::Quiet => {}
            Sink::Bar(b) => {
                b.set_position((f * PERMILLE as f64).round() as u64);
                b.set_message(stage.to_string());
            }
            Sink::Plain(p) => {
                let line = format!(
                    "{}: {:3.0}% {stage}{}",
                    self.label,
                    100.0 * f,
                    eta_text(self.started.elapsed(), f)
                );
                self.plain(p, line, f >= 1.0);
            }
        }
    }

    /// Progress of a counted task; `note` goes after the count (e.g. the state of a scan).
    pub fn set_count(&self, done: u64, total: u64, note: &str) {
        match &self.sink {
            Sink::Quiet => {}
            Sink::Bar(b) => {
                b.set_length(total);
                b.set_position(done);
                b.set_message(note.to_string());
            }
            Sink::Plain(p) => {
                let f = if total > 0 {
                    done as f64 / total as f64
                } else {
                    0.0
                };
                let line = format!(
                    "{}: {done}/{total} {}{}{}",
                    self.label,
                    self.unit,
                    if note.is_empty() {
                        String::new()
                    } else {
                        format!(", {note}")
                    },
                    eta_text(self.started.elapsed(), f)
                );
                self.plain(p, line, done >= total);
            }
        }
    }

    /// A line of results or diagnostics on stderr, printed above the bar on a terminal (so
    /// the bar is not torn) and as it is in a log; `--quiet` does not silence it.
    pub fn note(&self, line: &str) {
        match &self.sink {
            Sink::Bar(b) => b.println(line),
            _ => eprintln!("{line}"),
        }
    }

    fn plain(&self, p: &Mutex<Plain>, line: String, last: bool) {
        let Ok(mut p) = p.lock() else { return };
        let due = p.last.is_none_or(|t| t.elapsed() >= PLAIN_EVERY);
        if (due || last) && line != p.last_line {
            eprintln!("{line}");
            p.last = Some(Instant::now());
            p.last_line = line;
        }
    }

    /// Ends the bar (it stays on screen, complete) or the log's ticker.
    pub fn finish(&mut self) {
        if let Sink::Bar(b) = &self.sink {
            b.finish();
        }
        if let Some((stop, handle)) = self.ticker.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = handle.join();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Sink::Bar(b) = &self.sink {
            if !b.is_finished() {
                b.abandon();
            }
        }
        if let Some((stop, handle)) = self.ticker.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = handle.join();
        }
    }
}

/// `, eta 42 s` from the elapsed time and the fraction done; empty while unknown.
fn eta_text(elapsed: Duration, f: f64) -> String {
    if !(f > 0.01 && f < 1.0) {
        return String::new();
    }
    let left = elapsed.as_secs_f64() * (1.0 - f) / f;
    if left >= 120.0 {
        format!(", eta {:.0} min", left / 60.0)
    } else {
        format!(", eta {left:.0} s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_parse() {
        for t in [FRACTION_TEMPLATE, COUNT_TEMPLATE, SPINNER_TEMPLATE] {
            assert!(ProgressStyle::with_template(t).is_ok(), "{t}");
        }
    }

    #[test]
    fn eta_needs_some_progress() {
        assert_eq!(eta_text(Duration::from_secs(10), 0.0), "");
        assert_eq!(eta_text(Duration::from_secs(10), 0.5), ", eta 10 s");
        assert_eq!(eta_text(Duration::from_secs(100), 0.25), ", eta 5 min");
        assert_eq!(eta_text(Duration::from_secs(10), 1.0), "");
    }
}
