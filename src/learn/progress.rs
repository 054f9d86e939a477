//! An experiment's progress over its seeds on stderr: an `indicatif` bar on a terminal, with a
//! line above it per finished seed; the same lines alone when stderr is not a terminal (a log,
//! a pipe); nothing when quiet. Safe to call from the workers that run the seeds.

use super::record::EpisodeRecord;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// How the progress is shown.
enum Display {
    /// A bar on the terminal.
    Bar(ProgressBar),
    /// A line per finished seed.
    Lines,
    /// Nothing.
    Quiet,
}

/// The progress of an experiment of `total` seeds.
pub struct SeedProgress {
    display: Display,
    total: usize,
    done: AtomicUsize,
    started: Instant,
}

impl SeedProgress {
    /// Progress over `total` seeds: a bar if stderr is a terminal, lines otherwise, nothing if
    /// `quiet`.
    pub fn new(total: usize, quiet: bool) -> Self {
        let display = if quiet {
            Display::Quiet
        } else if std::io::stderr().is_terminal() {
            let bar =
                ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stderr());
            let style = ProgressStyle::with_template(
                "experiment {bar:40} {pos}/{len} seeds, {elapsed} elapsed, ~{eta} left",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar());
            bar.set_style(style);
            bar.tick();
            Display::Bar(bar)
        } else {
            Display::Lines
        };
        Self {
            display,
            total,
            done: AtomicUsize::new(0),
            started: Instant::now(),
        }
    }

    /// Whether a bar is shown (stderr is a terminal and not quiet).
    pub fn is_bar(&self) -> bool {
        matches!(self.display, Display::Bar(_))
    }

    /// Seed `seed` finished with `rows`: a line (above the bar, if any), and the bar advances.
    pub fn seed_done(&self, seed: u64, rows: &[EpisodeRecord]) {
        let n = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        let line = seed_line(
            seed,
            rows,
            n,
            self.total,
            self.started.elapsed().as_secs_f64(),
        );
        match &self.display {
            Display::Bar(bar) => {
                bar.println(line);
                bar.inc(1);
            }
            Display::Lines => eprintln!("{line}"),
            Display::Quiet => {}
        }
    }

    /// Removes the bar (the lines stay).
    pub fn finish(&self) {
        if let Display::Bar(bar) = &self.display {
            bar.finish_and_clear();
        }
    }
}

/// `experiment: seed 3 done (2/10, 41 s): final error 0.0042 m, slowest learner step 1.20 s`.
pub fn seed_line(
    seed: u64,
    rows: &[EpisodeRecord],
    n: usize,
    total: usize,
    seconds: f64,
) -> String {
    let last = rows.last();
    let outcome = match last.and_then(|r| r.final_error_m) {
        Some(e) => format!("final error {e:.4} m"),
        None => format!("success {}", last.is_some_and(|r| r.success)),
    };
    let learner = rows.iter().map(|r| r.learner_seconds).fold(0.0, f64::max);
    format!(
        "experiment: seed {seed} done ({n}/{total}, {seconds:.0} s): {outcome}, slowest learner step {learner:.2} s"
    )
}
