//! `Q(s,a) = E[R(s')] + γ E[V(s')]` with `s' ~ N(m(s,a), diag(σ²(s,a)))` from the dynamics GPs,
//! and `∂Q/∂a` by the chain rule through `m(a)` and `σ²(a)`. A search evaluates `Q` at one
//! state for many actions: [`ActionValue::at_state`] computes the state's share once.

use crate::dynamics::{DynamicsModel, DynamicsWorkspace};
use crate::reward::Reward;
use crate::value::ValueFunction;

/// The pieces `Q` is made of, borrowed: dynamics, reward, the value of the next state (absent
/// before the first sweep and at a finite horizon's last decision) and its weight.
#[derive(Debug, Clone, Copy)]
pub struct ActionValue<'a> {
    /// The learned dynamics.
    pub dynamics: &'a DynamicsModel,
    /// The saturating reward on the next state.
    pub reward: &'a Reward,
    /// The value function on the next state, if any.
    pub value: Option<&'a ValueFunction>,
    /// Weight of the next state's value: the discount `γ`, or 1 for a finite horizon.
    pub gamma: f64,
}

/// Scratch buffers for allocation-free evaluations of one [`ActionValue`].
#[derive(Debug, Clone)]
pub struct QWorkspace {
    dynamics: DynamicsWorkspace,
    mean: Vec<f64>,
    var: Vec<f64>,
    d_mean: Vec<f64>,
    d_var: Vec<f64>,
    dq_dmean: Vec<f64>,
    dq_dvar: Vec<f64>,
    tmp_mean: Vec<f64>,
    tmp_var: Vec<f64>,
}

impl QWorkspace {
    /// Buffers sized for `dynamics`.
    pub fn new(dynamics: &DynamicsModel) -> Self {
        let (ds, da) = (dynamics.state_dim(), dynamics.action_dim());
        Self {
            dynamics: dynamics.workspace(),
            mean: vec![0.0; ds],
            var: vec![0.0; ds],
            d_mean: vec![0.0; ds * da],
            d_var: vec![0.0; ds * da],
            dq_dmean: vec![0.0; ds],
            dq_dvar: vec![0.0; ds],
            tmp_mean: vec![0.0; ds],
            tmp_var: vec![0.0; ds],
        }
    }

    /// Mean of the next state predicted by the last evaluation.
    pub fn next_mean(&self) -> &[f64] {
        &self.mean
    }

    /// Variance of the next state predicted by the last evaluation.
    pub fn next_var(&self) -> &[f64] {
        &self.var
    }
}

/// `Q(s, ·)` at one state `s`: [`ActionValue::at_state`] computes once what the evaluations
/// at `s` share whatever the action (the dynamics' state part,
/// [`DynamicsModel::prepare_state`]), and each evaluation only the action's part, to the same
/// bits as [`ActionValue::eval`] and [`ActionValue::eval_with_gradient`].
#[derive(Debug)]
pub struct StateValue<'a, 'w> {
    q: ActionValue<'a>,
    s: &'w [f64],
    ws: &'w mut QWorkspace,
}

impl StateValue<'_, '_> {
    /// `Q(s, a)` (its value alone: the expectations' gradient passes are skipped).
    pub fn eval(&mut self, a: &[f64]) -> f64 {
        let (q, ws) = (&self.q, &mut *self.ws);
        q.dynamics
            .predict_prepared(self.s, a, &mut ws.dynamics, &mut ws.mean, &mut ws.var);
        let mut v = q.reward.expect_value(&ws.mean, &ws.var);
        if let Some(value) = q.value {
            v += q.gamma * value.expect_value(&ws.mean, &ws.var);
        }
        v
    }

    /// `Q(s, a)`, with `∂Q/∂a` written into `grad` (length `action_dim`).
    pub fn eval_with_gradient(&mut self, a: &[f64], grad: &mut [f64]) -> f64 {
        let (q, s) = (&self.q, self.s);
        q.chain(
            self.ws,
            grad,
            |dws, m, v, dm, dv| {
                q.dynamics
                    .predict_with_action_gradient_prepared(s, a, dws, m, v, dm, dv)
            },
            |r, m, v, dm, dv| r.expect(m, v, dm, dv),
            |f, m, v, dm, dv| f.expect(m, v, dm, dv),
        )
    }

    /// The workspace (the next state's prediction of the last evaluation).
    pub fn workspace(&self) -> &QWorkspace {
        self.ws
    }
}

impl<'a> ActionValue<'a> {
    /// `Q(s, ·)` at the state `s`, its state part computed now into `ws`.
    pub fn at_state<'w>(&self, s: &'w [f64], ws: &'w mut QWorkspace) -> StateValue<'a, 'w> {
        self.dynamics.prepare_state(s, &mut ws.dynamics);
        StateValue { q: *self, s, ws }
    }

    /// `Q(s, a)`.
    pub fn eval(&self, s: &[f64], a: &[f64], ws: &mut QWorkspace) -> f64 {
        self.at_state(s, ws).eval(a)
    }

    /// `Q(s, a)`, with `∂Q/∂a` written into `grad` (length `action_dim`).
    pub fn eval_with_gradient(
        &self,
        s: &[f64],
        a: &[f64],
        ws: &mut QWorkspace,
        grad: &mut [f64],
    ) -> f64 {
        self.at_state(s, ws).eval_with_gradient(a, grad)
    }

    /// `Q` and `∂Q/∂a` (into `grad`, by the chain rule): `predict` writes the next state's
    /// mean, variance and their action gradients into `ws`, then the reward's and the value's
    /// expectations (`reward`, `value`) take them; each with or without the vectorised code.
    #[inline(always)]
    fn chain(
        &self,
        ws: &mut QWorkspace,
        grad: &mut [f64],
        predict: impl FnOnce(&mut DynamicsWorkspace, &mut [f64], &mut [f64], &mut [f64], &mut [f64]),
        reward: impl FnOnce(&Reward, &[f64], &[f64], &mut [f64], &mut [f64]) -> f64,
        value: impl FnOnce(&ValueFunction, &[f64], &[f64], &mut [f64], &mut [f64]) -> f64,
    ) -> f64 {
        let (ds, da) = (self.dynamics.state_dim(), self.dynamics.action_dim());
        predict(
            &mut ws.dynamics,
            &mut ws.mean,
            &mut ws.var,
            &mut ws.d_mean,
            &mut ws.d_var,
        );
        let mut q = reward(
            self.reward,
            &ws.mean,
            &ws.var,
            &mut ws.dq_dmean,
            &mut ws.dq_dvar,
        );
        if let Some(f) = self.value {
            q += self.gamma * value(f, &ws.mean, &ws.var, &mut ws.tmp_mean, &mut ws.tmp_var);
            for j in 0..ds {
                ws.dq_dmean[j] += self.gamma * ws.tmp_mean[j];
                ws.dq_dvar[j] += self.gamma * ws.tmp_var[j];
            }
        }
        for (c, g) in grad.iter_mut().enumerate().take(da) {
            let mut acc = 0.0;
            for j in 0..ds {
                acc +=
                    ws.dq_dmean[j] * ws.d_mean[j * da + c] + ws.dq_dvar[j] * ws.d_var[j * da + c];
            }
            *g = acc;
        }
        q
    }

    /// [`Self::eval_with_gradient`] through the plain scalar code of the dynamics predictions
    /// and the expectations (the reference the vectorised path is tested and benchmarked
    /// against).
    pub fn eval_with_gradient_scalar(
        &self,
        s: &[f64],
        a: &[f64],
        ws: &mut QWorkspace,
        grad: &mut [f64],
    ) -> f64 {
        self.chain(
            ws,
            grad,
            |dws, m, v, dm, dv| {
                self.dynamics
                    .predict_with_action_gradient_scalar(s, a, dws, m, v, dm, dv)
            },
            |r, m, v, dm, dv| r.expect_scalar(m, v, dm, dv),
            |f, m, v, dm, dv| f.expect_scalar(m, v, dm, dv),
        )
    }
}
