//! The dynamics model: one GP per state dimension on the input `x = [s; a]`, trained on the
//! differences `Δ_j = s'_j − s_j`, predicting `s' ~ N(s + μ(x), diag(σ²(x)))`.

use crate::data::transitions::Transitions;
use crate::gp::fit::RelativeBounds;
use crate::gp::{fit, FitOptions, Gp, GpError, GpWorkspace};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How to fit the dynamics GPs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsFitConfig {
    /// Hyperparameter bounds relative to the spread of the data.
    pub bounds: RelativeBounds,
    /// Random restarts of the likelihood maximisation per state dimension.
    pub restarts: usize,
    /// L-BFGS iteration cap per start.
    pub max_iterations: usize,
    /// Seed of the random restarts.
    pub seed: u64,
}

impl Default for DynamicsFitConfig {
    fn default() -> Self {
        Self {
            bounds: RelativeBounds::default(),
            restarts: 4,
            max_iterations: 200,
            seed: 0,
        }
    }
}

/// One GP per state dimension predicting the next state from the state and the action.
#[derive(Debug, Clone)]
pub struct DynamicsModel {
    state_dim: usize,
    action_dim: usize,
    gps: Vec<Gp>,
}

/// Scratch buffers for allocation-free predictions from one [`DynamicsModel`].
#[derive(Debug, Clone)]
pub struct DynamicsWorkspace {
    x: Vec<f64>,
    gp: GpWorkspace,
}

impl DynamicsModel {
    /// Fits one GP per state dimension on the transitions.
    pub fn fit(data: &Transitions, config: &DynamicsFitConfig) -> Result<Self, GpError> {
        let (ds, da) = (data.state_dim(), data.action_dim());
        if data.is_empty() {
            return Err(GpError::NoData);
        }
        let inputs = Self::inputs_of(data);
        let gps = (0..ds)
            .into_par_iter()
            .map(|j| {
                let targets: Vec<f64> = (0..data.len())
                    .map(|i| data.next_state(i)[j] - data.state(i)[j])
                    .collect();
                let options = FitOptions {
                    bounds: config.bounds.resolve(&inputs, ds + da, &targets),
                    restarts: config.restarts,
                    max_iterations: config.max_iterations,
                    seed: config.seed.wrapping_add(j as u64),
                };
                fit(&inputs, ds + da, &targets, &options)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            state_dim: ds,
            action_dim: da,
            gps,
        })
    }

    /// A model from already conditioned GPs (one per state dimension, each on `ds + da` inputs).
    pub fn from_gps(state_dim: usize, action_dim: usize, gps: Vec<Gp>) -> Result<Self, GpError> {
        if gps.len() != state_dim {
            return Err(GpError::Dimension(format!(
                "{} GPs for {state_dim} state dimensions",
                gps.len()
            )));
        }
        if let Some((j, gp)) = gps
            .iter()
            .enumerate()
            .find(|(_, gp)| gp.input_dim() != state_dim + action_dim)
        {
            return Err(GpError::Dimension(format!(
                "GP {j} has {} inputs, expected {}",
                gp.input_dim(),
                state_dim + action_dim
            )));
        }
        if let Some(j) = (1..gps.len()).find(|j| gps[*j].len() != gps[0].len()) {
            return Err(GpError::Dimension(format!(
                "GP {j} has {} training points, GP 0 has {}",
                gps[j].len(),
                gps[0].len()
            )));
        }
        Ok(Self {
            state_dim,
            action_dim,
            gps,
        })
    }

    /// The GP inputs `[s; a]` of every transition, row-major.
    pub fn inputs_of(data: &Transitions) -> Vec<f64> {
        let mut inputs = Vec::with_capacity(data.len() * (data.state_dim() + data.action_dim()));
        for i in 0..data.len() {
            inputs.extend_from_slice(data.state(i));
            inputs.extend_from_slice(data.action(i));
        }
        inputs
    }

    /// State dimension.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Action dimension.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The GP of each state dimension.
    pub fn gps(&self) -> &[Gp] {
        &self.gps
    }

    /// Number of training transitions.
    pub fn len(&self) -> usize {
        self.gps[0].len()
    }

    /// Whether the model has no training data (never true for a constructed model).
    pub fn is_empty(&self) -> bool {
        self.gps.is_empty() || self.gps[0].is_empty()
    }

    /// Buffers sized for this model.
    pub fn workspace(&self) -> DynamicsWorkspace {
        DynamicsWorkspace {
            x: vec![0.0; self.state_dim + self.action_dim],
            gp: GpWorkspace::new(self.len(), self.action_dim),
        }
    }

    /// Mean and variance of the next state for state `s` and action `a`.
    pub fn predict(
        &self,
        s: &[f64],
        a: &[f64],
        ws: &mut DynamicsWorkspace,
        mean: &mut [f64],
        var: &mut [f64],
    ) {
        ws.x[..self.state_dim].copy_from_slice(s);
        ws.x[self.state_dim..].copy_from_slice(a);
        for (j, gp) in self.gps.iter().enumerate() {
            let (m, v) = gp.predict(&ws.x, &mut ws.gp);
            mean[j] = s[j] + m;
            var[j] = v;
        }
    }

    /// Like [`Self::predict`], and writes `∂mean_j/∂a_c` and `∂var_j/∂a_c` row-major
    /// (`state_dim` rows of `action_dim` values) into `d_mean` and `d_var`.
    #[allow(clippy::too_many_arguments)]
    pub fn predict_with_action_gradient(
        &self,
        s: &[f64],
        a: &[f64],
        ws: &mut DynamicsWorkspace,
        mean: &mut [f64],
        var: &mut [f64],
        d_mean: &mut [f64],
        d_var: &mut [f64],
    ) {
        let (ds, da) = (self.state_dim, self.action_dim);
        ws.x[..ds].copy_from_slice(s);
        ws.x[ds..].copy_from_slice(a);
        for (j, gp) in self.gps.iter().enumerate() {
            let (m, v) = gp.predict_with_gradient(
                &ws.x,
                ds,
                &mut ws.gp,
                &mut d_mean[j * da..(j + 1) * da],
                &mut d_var[j * da..(j + 1) * da],
            );
            mean[j] = s[j] + m;
            var[j] = v;
        }
    }
}
