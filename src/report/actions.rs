//! The actions over time, one panel per episode: the robot's wheel speeds (rpm) or the car's
//! force, each held from its decision to the next (a step line), on the action box's scale.

use super::canvas::{
    colour, integer_tick, legend, line_key, segments, text, tick, DrawResult, Figure,
};
use super::data::RunData;
use super::paths::episode_label;
use crate::learn::TaskKind;
use plotters::coord::Shift;
use plotters::prelude::*;

/// The actions of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionLine {
    /// The panel's title.
    pub label: String,
    /// The start of each decision, and last the end of the episode: one more than `actions`.
    pub times: Vec<f64>,
    /// The action of each decision.
    pub actions: Vec<Vec<f64>>,
}

/// What the actions figure plots.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionsSeries {
    /// The action entries' names (`transitions.csv`'s columns, e.g. `wheel0_rpm`).
    pub names: Vec<String>,
    /// The action box, the panels' vertical range.
    pub range: (f64, f64),
    /// The vertical axis' description, with the unit.
    pub y_desc: String,
    /// The horizontal axis' description, with the unit.
    pub x_desc: String,
    /// One per episode.
    pub episodes: Vec<ActionLine>,
}

/// The actions of every episode of `run`.
pub fn series(run: &RunData) -> ActionsSeries {
    let task = &run.task;
    let (step, x_desc) = match task.kind {
        TaskKind::Robotino | TaskKind::Gymnasium => (task.decision_seconds, "time (s)"),
        TaskKind::MountainCar => (task.decision_every as f64, "time (simulator steps)"),
    };
    let lo = task
        .action_box
        .lo
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = task
        .action_box
        .hi
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    ActionsSeries {
        names: task.action_names(),
        range: (lo, hi),
        y_desc: match task.kind {
            TaskKind::Robotino => "wheel speed (rpm)".into(),
            TaskKind::MountainCar => "force (action, −1 to 1)".into(),
            TaskKind::Gymnasium => "action (the environment's action space)".into(),
        },
        x_desc: x_desc.into(),
        episodes: run
            .trajectories
            .iter()
            .map(|t| ActionLine {
                label: episode_label(run, t.episode),
                times: (0..=t.actions.len()).map(|k| k as f64 * step).collect(),
                actions: t.actions.clone(),
            })
            .collect(),
    }
}

/// Panels side by side from this many episodes on.
const TWO_COLUMNS_FROM: usize = 5;
/// Height of one panel, pixels.
const PANEL_HEIGHT: u32 = 260;

impl ActionsSeries {
    fn columns(&self) -> usize {
        if self.episodes.len() >= TWO_COLUMNS_FROM {
            2
        } else {
            1
        }
    }
}

impl Figure for ActionsSeries {
    fn size(&self) -> (u32, u32) {
        let rows = self.episodes.len().div_ceil(self.columns()).max(1);
        (1200, PANEL_HEIGHT * rows as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let columns = self.columns();
        let rows = self.episodes.len().div_ceil(columns).max(1);
        let panels = root.split_evenly((rows, columns));
        let margin = 0.05 * (self.range.1 - self.range.0).abs().max(1e-9);
        let y = (self.range.0 - margin)..(self.range.1 + margin);
        for (episode, area) in self.episodes.iter().zip(&panels) {
            let end = episode.times.last().copied().unwrap_or(1.0).max(1e-9);
            let mut chart = ChartBuilder::on(area)
                .caption(episode.label.as_str(), text(16.0))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..end, y.clone())?;
            let whole = end >= 10.0;
            chart
                .configure_mesh()
                .x_desc(self.x_desc.as_str())
                .y_desc(self.y_desc.as_str())
                .x_label_formatter(&|v| if whole { integer_tick(*v) } else { tick(*v) })
                .y_label_formatter(&|v| tick(*v))
                .label_style(text(13.0))
                .axis_desc_style(text(14.0))
                .draw()?;
            for (j, name) in self.names.iter().enumerate() {
                let c = colour(j);
                let mut steps = Vec::with_capacity(2 * episode.actions.len());
                for (k, a) in episode.actions.iter().enumerate() {
                    steps.push((episode.times[k], a[j]));
                    steps.push((episode.times[k + 1], a[j]));
                }
                chart
                    .draw_series(segments(&chart, &steps, c.stroke_width(2)))?
                    .label(name.as_str())
                    .legend(line_key(c, 2));
            }
            legend(&mut chart, SeriesLabelPosition::UpperRight, 12.0)?;
        }
        Ok(())
    }
}
