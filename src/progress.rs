//! Progress on stderr: a bar on a terminal; elsewhere (a Slurm log, CI) a plain line at the
//! start, every few seconds (`HEVSWEEP_PROGRESS_S`, default 10) and at the end.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Seconds between two plain progress lines when stderr is not a terminal.
const DEFAULT_EVERY_S: f64 = 10.0;

/// Whether a long single run shows progress of its own ([`within`]).
static WITHIN: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Lets a long run of one variant (a DP's passes) show its own progress: for the commands that
/// run single variants with no progress of their own (`run` of a design's list, `trace`).
pub fn allow_within(on: bool) {
    WITHIN.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// The progress of one long variant (hidden unless [`allow_within`] turned it on).
pub fn within(label: &str, unit: &str, total: u64) -> Progress {
    let on = WITHIN.load(std::sync::atomic::Ordering::Relaxed);
    Progress::new(label, unit, total, 0, !on)
}

pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    plain: Option<Plain>,
}

struct Plain {
    label: String,
    /// What runs now (`Progress::stage`), shown after the label.
    stage: String,
    unit: String,
    total: u64,
    done: u64,
    start_done: u64,
    start: Instant,
    last: Instant,
    every: Duration,
}

impl Plain {
    fn line(&self) {
        let el = self.start.elapsed().as_secs_f64();
        let rate = if el > 0.0 {
            (self.done - self.start_done) as f64 / el
        } else {
            0.0
        };
        let left = self.total.saturating_sub(self.done);
        let eta = if rate > 0.0 {
            format!(", ETA {:.0} s", left as f64 / rate)
        } else {
            String::new()
        };
        let pct = if self.total > 0 {
            100.0 * self.done as f64 / self.total as f64
        } else {
            100.0
        };
        let stage = if self.stage.is_empty() {
            String::new()
        } else {
            format!(" {}:", self.stage)
        };
        eprintln!(
            "{}:{stage} {}/{} {} ({pct:.1} %), {el:.0} s, {rate:.1}/s{eta}",
            self.label, self.done, self.total, self.unit
        );
    }
}

impl Progress {
    /// Progress over `total` items (`done` of them already). Hidden when `quiet`.
    pub fn new(label: &str, unit: &str, total: u64, done: u64, quiet: bool) -> Progress {
        Progress::staged(label, "", unit, total, done, quiet)
    }

    /// As `new`, naming what runs first (`stage`).
    pub fn staged(
        label: &str,
        stage: &str,
        unit: &str,
        total: u64,
        done: u64,
        quiet: bool,
    ) -> Progress {
        if quiet {
            return Progress {
                bar: None,
                plain: None,
            };
        }
        if std::io::stderr().is_terminal() {
            let style = indicatif::ProgressStyle::with_template(&format!(
                "{label} {{msg}} {{spinner}} {{elapsed_precise}} {{wide_bar}} {{pos}}/{{len}} {unit}, {{rate}}, ETA {{eta}}"
            ))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .with_key(
                "rate",
                |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = write!(w, "{:.1}/s", s.per_sec());
                },
            );
            let bar = indicatif::ProgressBar::new(total)
                .with_style(style)
                .with_position(done)
                .with_message(stage.to_string());
            // The spinner and the elapsed time move during a long call as well.
            bar.enable_steady_tick(Duration::from_millis(250));
            return Progress {
                bar: Some(bar),
                plain: None,
            };
        }
        let every = std::env::var("HEVSWEEP_PROGRESS_S")
            .ok()
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|v| v.is_finite() && *v >= 0.0)
            .unwrap_or(DEFAULT_EVERY_S);
        let now = Instant::now();
        let p = Plain {
            label: label.to_string(),
            stage: stage.to_string(),
            unit: unit.to_string(),
            total,
            done,
            start_done: done,
            start: now,
            last: now,
            every: Duration::from_secs_f64(every),
        };
        p.line();
        Progress {
            bar: None,
            plain: Some(p),
        }
    }

    /// Names what runs from now on ("case 2/4 cpu", "cpu path"): beside the bar, or in the plain
    /// lines, one of which is printed at once unless the last is younger than the interval.
    pub fn stage(&mut self, what: &str) {
        if let Some(b) = &self.bar {
            b.set_message(what.to_string());
        }
        if let Some(p) = &mut self.plain {
            if p.stage == what {
                return;
            }
            p.stage = what.to_string();
            if p.last.elapsed() >= p.every {
                p.last = Instant::now();
                p.line();
            }
        }
    }

    pub fn inc(&mut self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
        if let Some(p) = &mut self.plain {
            p.done += n;
            if p.last.elapsed() >= p.every && p.done < p.total {
                p.last = Instant::now();
                p.line();
            }
        }
    }

    /// Clears the bar, or prints the last plain line.
    pub fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
        if let Some(p) = self.plain {
            p.line();
        }
    }
}
