//! The paths driven: for the robot, `(x, y)` in the start frame at each decision and at the
//! end, with the start, the goal and the success circle (the whole path, and a close-up of the
//! goal); for the car, whose state is `(x, v)`, the position over time and the phase portrait
//! `(x, v)`. From `transitions.csv`: the learning state (the robot's odometry), not per tick.

use super::canvas::{
    self, colour, dashed, extent, line_key, linear_chart, padded, segments, tick, DrawResult,
    Figure,
};
use super::data::{RunData, Trajectory};
use crate::learn::TaskKind;
use crate::plant::mountain_car::GOAL_POSITION;
use plotters::coord::Shift;
use plotters::prelude::*;

/// One path: an episode of a run, or a seed's episode in an experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct PathLine {
    /// The legend's label.
    pub label: String,
    /// The time of each state: the robot's seconds, the car's simulator steps.
    pub times: Vec<f64>,
    /// The learning state at each decision, then the final next state.
    pub states: Vec<Vec<f64>>,
}

/// What the paths figure plots.
#[derive(Debug, Clone, PartialEq)]
pub struct PathsSeries {
    /// The task: an `(x, y)` path or the car's `x` over time.
    pub kind: TaskKind,
    /// One line per episode (run) or seed (experiment).
    pub lines: Vec<PathLine>,
    /// Robot: the goal `(x, y)`, metres.
    pub goal: Option<[f64; 2]>,
    /// Robot: the success radius, metres.
    pub success_error_m: f64,
    /// What the title says the lines are.
    pub subject: String,
    /// The names of the learning state's entries (the axes of a non-robot figure).
    pub state_names: Vec<String>,
}

/// The time of decision `k` of `run`'s task: seconds for the robot, simulator steps for the car.
fn time_of(run: &RunData, k: usize) -> f64 {
    match run.task.kind {
        TaskKind::Robotino | TaskKind::Gymnasium => k as f64 * run.task.decision_seconds,
        TaskKind::MountainCar => (k * run.task.decision_every) as f64,
    }
}

/// The path of `trajectory` of `run`, labelled `label`.
pub fn path_line(run: &RunData, trajectory: &Trajectory, label: String) -> PathLine {
    PathLine {
        label,
        times: (0..trajectory.states.len())
            .map(|k| time_of(run, k))
            .collect(),
        states: trajectory.states.clone(),
    }
}

/// `episode N` (with `(random)` for the run's random episodes).
pub fn episode_label(run: &RunData, episode: usize) -> String {
    if episode <= run.config.episodes.random {
        format!("episode {episode} (random)")
    } else {
        format!("episode {episode}")
    }
}

/// The paths of every episode of `run`.
pub fn run_series(run: &RunData) -> PathsSeries {
    PathsSeries {
        kind: run.task.kind,
        lines: run
            .trajectories
            .iter()
            .map(|t| path_line(run, t, episode_label(run, t.episode)))
            .collect(),
        goal: run.task.goal_xy,
        success_error_m: run.task.success_error_m,
        state_names: run.task.state_names.clone(),
        subject: "each episode".into(),
    }
}

/// The last episode of every seed of an experiment (`seeds` in order, labelled by `label`).
pub fn seeds_series<'a>(
    seeds: impl IntoIterator<Item = (String, &'a RunData)>,
) -> Option<PathsSeries> {
    let mut first: Option<&RunData> = None;
    let mut lines = Vec::new();
    for (label, run) in seeds {
        first.get_or_insert(run);
        if let Some(t) = run.trajectories.last() {
            lines.push(path_line(run, t, format!("{label}, episode {}", t.episode)));
        }
    }
    let run = first?;
    Some(PathsSeries {
        kind: run.task.kind,
        lines,
        goal: run.task.goal_xy,
        success_error_m: run.task.success_error_m,
        state_names: run.task.state_names.clone(),
        subject: "the last episode of each seed".into(),
    })
}

impl Figure for PathsSeries {
    fn size(&self) -> (u32, u32) {
        (1400, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (left, right) = root.split_horizontally(700);
        match (self.kind, self.goal) {
            (TaskKind::Robotino, Some(goal)) => {
                let all = self.lines.iter().flat_map(|l| l.states.iter());
                let (x0, x1) = extent(all.clone().map(|s| s[0]).chain([0.0, goal[0]]));
                let (y0, y1) = extent(all.map(|s| s[1]).chain([0.0, goal[1]]));
                let view = square_view(padded(x0, x1, 0.08), padded(y0, y1, 0.08));
                self.planar(
                    &left,
                    &format!("paths of {} (odometry, start frame)", self.subject),
                    view,
                    goal,
                    true,
                )?;
                let half = (4.0 * self.success_error_m).max(0.05);
                let close = (
                    (goal[0] - half)..(goal[0] + half),
                    (goal[1] - half)..(goal[1] + half),
                );
                self.planar(
                    &right,
                    &format!("near the goal: ±{} cm", tick(half * 100.0)),
                    close,
                    goal,
                    false,
                )
            }
            _ => self.car(&left, &right),
        }
    }
}

/// The smaller of two ranges widened about its centre to the other's length, so that a square
/// panel shows metres at the same scale on both axes.
fn square_view(x: std::ops::Range<f64>, y: std::ops::Range<f64>) -> View {
    let span = (x.end - x.start).max(y.end - y.start);
    let centred = |r: std::ops::Range<f64>| {
        let c = 0.5 * (r.start + r.end);
        (c - 0.5 * span)..(c + 0.5 * span)
    };
    (centred(x), centred(y))
}

type View = (std::ops::Range<f64>, std::ops::Range<f64>);

/// The segment `a`–`b` cut to the rectangle `view` (Liang–Barsky), `None` if it misses it.
fn clip_segment(a: (f64, f64), b: (f64, f64), view: &View) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - view.0.start),
        (dx, view.0.end - a.0),
        (-dy, a.1 - view.1.start),
        (dy, view.1.end - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// The parts of the polyline `points` inside `view`, each a polyline (plotters draws a line
/// past its chart's range at the range's edge, so a close-up must cut its lines itself).
fn clip_polyline(points: &[(f64, f64)], view: &View) -> Vec<Vec<(f64, f64)>> {
    let mut pieces: Vec<Vec<(f64, f64)>> = Vec::new();
    for w in points.windows(2) {
        let Some((a, b)) = clip_segment(w[0], w[1], view) else {
            continue;
        };
        match pieces.last_mut() {
            Some(last) if last.last() == Some(&a) => last.push(b),
            _ => pieces.push(vec![a, b]),
        }
    }
    pieces
}

impl PathsSeries {
    /// One `(x, y)` panel over `view`: the paths, each decision a dot and the end a larger one,
    /// the start, the goal and the success circle.
    fn planar<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        title: &str,
        view: View,
        goal: [f64; 2],
        legend: bool,
    ) -> DrawResult<DB> {
        let mut chart = linear_chart(
            area,
            title,
            (view.0.clone(), view.1.clone()),
            ("x (m)", "y (m)"),
        )?;
        let r = self.success_error_m;
        let circle: Vec<(f64, f64)> = (0..=96)
            .map(|k| {
                let a = k as f64 / 96.0 * std::f64::consts::TAU;
                (goal[0] + r * a.cos(), goal[1] + r * a.sin())
            })
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                circle.clone(),
                GREEN.mix(0.15).filled(),
            )))?
            .label(format!("goal and {} cm success circle", tick(r * 100.0)))
            .legend(|(x, y)| Circle::new((x + 12, y), 6, GREEN.mix(0.6).filled()));
        chart.draw_series(segments(&chart, &circle, GREEN.stroke_width(2)))?;
        chart.draw_series(std::iter::once(Cross::new(
            (goal[0], goal[1]),
            8,
            BLACK.stroke_width(2),
        )))?;
        let inside = |p: &(f64, f64)| view.0.contains(&p.0) && view.1.contains(&p.1);
        for (i, line) in self.lines.iter().enumerate() {
            let c = colour(i);
            let points: Vec<(f64, f64)> = line
                .states
                .iter()
                .map(|s| (s[0], s.get(1).copied().unwrap_or(0.0)))
                .collect();
            for (k, piece) in clip_polyline(&points, &view).into_iter().enumerate() {
                let series = chart.draw_series(segments(&chart, &piece, c.stroke_width(2)))?;
                if legend && k == 0 {
                    series.label(line.label.as_str()).legend(line_key(c, 2));
                }
            }
            chart.draw_series(
                points
                    .iter()
                    .filter(|p| inside(p))
                    .map(|p| Circle::new(*p, 3, c.filled())),
            )?;
            if let Some(end) = points.last().filter(|p| inside(p)) {
                chart.draw_series(std::iter::once(Circle::new(*end, 6, c.stroke_width(2))))?;
            }
        }
        if let Some(start) = self
            .lines
            .first()
            .and_then(|l| l.states.first())
            .map(|s| (s[0], s[1]))
            .filter(|p| inside(p))
        {
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    start,
                    9,
                    BLACK.filled(),
                )))?
                .label("start")
                .legend(|(x, y)| TriangleMarker::new((x + 12, y), 7, BLACK.filled()));
        }
        if legend {
            canvas::legend(&mut chart, SeriesLabelPosition::UpperLeft, 14.0)?;
        }
        Ok(())
    }

    /// The car: `x` over time with the goal line (left), and the phase portrait (right).
    fn car<DB: DrawingBackend>(
        &self,
        left: &DrawingArea<DB, Shift>,
        right: &DrawingArea<DB, Shift>,
    ) -> DrawResult<DB> {
        let states = || self.lines.iter().flat_map(|l| l.states.iter());
        let (t0, t1) = extent(self.lines.iter().flat_map(|l| l.times.iter().copied()));
        // The car's goal line; a Gymnasium task's entries have none the figure knows.
        let car = self.kind == TaskKind::MountainCar;
        let goal = car.then_some(GOAL_POSITION);
        let name = |i: usize| self.state_names.get(i).cloned().unwrap_or_default();
        let (first, second) = if car {
            ("x".to_string(), "v".to_string())
        } else {
            (name(0), name(1))
        };
        let (x0, x1) = extent(states().map(|s| s[0]).chain(goal));
        let (v0, v1) = extent(states().map(|s| s.get(1).copied().unwrap_or(0.0)));
        let (title, time) = if car {
            (
                format!("position of {}", self.subject),
                "time (simulator steps)",
            )
        } else {
            (format!("{first} of {}", self.subject), "time (s)")
        };
        let mut chart = linear_chart(
            left,
            &title,
            (padded(t0, t1, 0.02), padded(x0, x1, 0.05)),
            (time, first.as_str()),
        )?;
        for (i, line) in self.lines.iter().enumerate() {
            let c = colour(i);
            let points: Vec<(f64, f64)> = line
                .times
                .iter()
                .zip(&line.states)
                .map(|(t, s)| (*t, s[0]))
                .collect();
            chart
                .draw_series(segments(&chart, &points, c.stroke_width(2)))?
                .label(line.label.as_str())
                .legend(line_key(c, 2));
        }
        let (a, b) = (chart.x_range().start, chart.x_range().end);
        if let Some(g) = goal {
            chart
                .draw_series(dashed((a, g), (b, g)))?
                .label(format!("goal: x ≥ {g}"))
                .legend(line_key(BLACK, 1));
        }
        canvas::legend(&mut chart, SeriesLabelPosition::LowerRight, 14.0)?;
        let mut phase = linear_chart(
            right,
            "phase portrait (each decision; colours as on the left)",
            (padded(x0, x1, 0.05), padded(v0, v1, 0.05)),
            (first.as_str(), second.as_str()),
        )?;
        for (i, line) in self.lines.iter().enumerate() {
            let c = colour(i);
            let points: Vec<(f64, f64)> = line
                .states
                .iter()
                .map(|s| (s[0], s.get(1).copied().unwrap_or(0.0)))
                .collect();
            phase.draw_series(segments(&phase, &points, c.stroke_width(2)))?;
            phase.draw_series(points.iter().map(|p| Circle::new(*p, 3, c.filled())))?;
        }
        let (v_lo, v_hi) = (phase.y_range().start, phase.y_range().end);
        if let Some(g) = goal {
            phase.draw_series(dashed((g, v_lo), (g, v_hi)))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_cut_at_the_view() {
        let view: View = (0.0..1.0, 0.0..1.0);
        // In, out through the right edge, back in through the top: two pieces.
        let pieces = clip_polyline(&[(0.5, 0.5), (1.5, 0.5), (0.5, 2.0), (0.5, 0.8)], &view);
        assert_eq!(pieces.len(), 2, "{pieces:?}");
        assert_eq!(pieces[0], vec![(0.5, 0.5), (1.0, 0.5)]);
        assert_eq!(pieces[1], vec![(0.5, 1.0), (0.5, 0.8)]);
        // A segment that misses the view entirely.
        assert!(clip_segment((2.0, 2.0), (3.0, 2.5), &view).is_none());
        assert!(clip_segment((-1.0, 2.0), (2.0, 2.0), &view).is_none());
    }
}
