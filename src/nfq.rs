//! Neural Fitted Q iteration (Riedmiller, 2005): a multilayer perceptron `Q(s, a)` over the
//! state and a discrete action set, fitted by Rprop to the targets `r + γ max_b Q(s', b)` of
//! every transition, iteration after iteration; the policy is greedy in `Q`.
//!
//! The first building block of issue 16's NFQ learner: the network, its training and the
//! iteration, checked against exact value iteration on a known MDP. It is not yet a learner of
//! the stack (`learner.algorithm`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A perceptron with `tanh` hidden layers and one linear output.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    /// Layer widths, inputs first, the output (1) last.
    widths: Vec<usize>,
    /// Every weight and bias, layer by layer: for each layer its `out × in` weights (row per
    /// output unit) and then its `out` biases.
    params: Vec<f64>,
}

impl Mlp {
    /// A network of `inputs` inputs and the `hidden` widths, weights drawn uniformly in
    /// `±1/√fan_in` from `seed`.
    pub fn new(inputs: usize, hidden: &[usize], seed: u64) -> Self {
        let mut widths = vec![inputs];
        widths.extend_from_slice(hidden);
        widths.push(1);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut params = Vec::new();
        for pair in widths.windows(2) {
            let (fan_in, out) = (pair[0], pair[1]);
            let r = 1.0 / (fan_in as f64).sqrt();
            params.extend((0..out * fan_in).map(|_| rng.random_range(-r..r)));
            params.extend(std::iter::repeat_n(0.0, out));
        }
        Self { widths, params }
    }

    /// Number of weights and biases.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// Whether the network has no parameters (never: it has at least the output bias).
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// The output for input `x`.
    pub fn eval(&self, x: &[f64]) -> f64 {
        self.forward(x)
            .last()
            .and_then(|l| l.first())
            .copied()
            .unwrap_or(0.0)
    }

    /// Every layer's activations, the input first.
    fn forward(&self, x: &[f64]) -> Vec<Vec<f64>> {
        let mut acts = vec![x.to_vec()];
        let mut at = 0;
        let layers = self.widths.len() - 1;
        for (l, pair) in self.widths.windows(2).enumerate() {
            let (fan_in, out) = (pair[0], pair[1]);
            let (w, b) = (
                &self.params[at..at + out * fan_in],
                &self.params[at + out * fan_in..at + out * fan_in + out],
            );
            at += out * fan_in + out;
            let prev = &acts[l];
            let next: Vec<f64> = (0..out)
                .map(|o| {
                    let z = b[o]
                        + w[o * fan_in..(o + 1) * fan_in]
                            .iter()
                            .zip(prev)
                            .map(|(wi, xi)| wi * xi)
                            .sum::<f64>();
                    if l + 1 < layers {
                        z.tanh()
                    } else {
                        z
                    }
                })
                .collect();
            acts.push(next);
        }
        acts
    }

    /// The mean squared error over `(inputs, targets)` and its gradient in the parameters.
    pub fn loss_and_gradient(&self, inputs: &[Vec<f64>], targets: &[f64]) -> (f64, Vec<f64>) {
        let mut grad = vec![0.0; self.params.len()];
        let mut loss = 0.0;
        let n = inputs.len().max(1) as f64;
        let layers = self.widths.len() - 1;
        // Offsets of each layer's weights.
        let mut offsets = Vec::with_capacity(layers);
        let mut at = 0;
        for pair in self.widths.windows(2) {
            offsets.push(at);
            at += pair[1] * pair[0] + pair[1];
        }
        for (x, y) in inputs.iter().zip(targets) {
            let acts = self.forward(x);
            let err = acts[layers][0] - y;
            loss += err * err / n;
            // delta of the output layer's pre-activation (linear output).
            let mut delta = vec![2.0 * err / n];
            for l in (0..layers).rev() {
                let (fan_in, out) = (self.widths[l], self.widths[l + 1]);
                let prev = &acts[l];
                let off = offsets[l];
                for o in 0..out {
                    for i in 0..fan_in {
                        grad[off + o * fan_in + i] += delta[o] * prev[i];
                    }
                    grad[off + out * fan_in + o] += delta[o];
                }
                if l > 0 {
                    // Back through the weights, then through tanh of layer l's activations.
                    let w = &self.params[off..off + out * fan_in];
                    delta = (0..fan_in)
                        .map(|i| {
                            let back: f64 = (0..out).map(|o| delta[o] * w[o * fan_in + i]).sum();
                            back * (1.0 - prev[i] * prev[i])
                        })
                        .collect();
                }
            }
        }
        (loss, grad)
    }
}

/// Rprop settings (iRprop⁻, Igel & Hüsken 2000, the variant NFQ's implementations use).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpropConfig {
    /// Epochs (full-batch steps) per fit.
    pub epochs: usize,
    /// First step size of every parameter.
    pub initial_step: f64,
    /// Step growth when the gradient keeps its sign.
    pub increase: f64,
    /// Step shrink when it flips.
    pub decrease: f64,
    /// Largest step.
    pub max_step: f64,
    /// Smallest step.
    pub min_step: f64,
}

impl Default for RpropConfig {
    fn default() -> Self {
        Self {
            epochs: 300,
            initial_step: 0.1,
            increase: 1.2,
            decrease: 0.5,
            max_step: 50.0,
            min_step: 1e-6,
        }
    }
}

/// Fits `net` to `(inputs, targets)` by full-batch iRprop⁻; returns the final loss.
pub fn rprop_fit(net: &mut Mlp, inputs: &[Vec<f64>], targets: &[f64], c: &RpropConfig) -> f64 {
    let mut steps = vec![c.initial_step; net.len()];
    let mut last = vec![0.0; net.len()];
    let mut loss = f64::INFINITY;
    for _ in 0..c.epochs {
        let (l, mut g) = net.loss_and_gradient(inputs, targets);
        loss = l;
        for k in 0..net.len() {
            let sign = g[k] * last[k];
            if sign > 0.0 {
                steps[k] = (steps[k] * c.increase).min(c.max_step);
            } else if sign < 0.0 {
                steps[k] = (steps[k] * c.decrease).max(c.min_step);
                g[k] = 0.0;
            }
            net.params[k] -= g[k].signum() * steps[k] * f64::from(g[k] != 0.0);
            last[k] = g[k];
        }
    }
    loss
}

/// One transition with a discrete action: `action` indexes the action set.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteTransition {
    /// The state.
    pub state: Vec<f64>,
    /// Index of the action taken.
    pub action: usize,
    /// The reward received.
    pub reward: f64,
    /// The next state.
    pub next_state: Vec<f64>,
    /// The episode ended there (no value after it).
    pub terminal: bool,
}

/// Fitted Q iteration settings.
#[derive(Debug, Clone, PartialEq)]
pub struct NfqConfig {
    /// Discount.
    pub gamma: f64,
    /// Iterations (target recomputations).
    pub iterations: usize,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// The network's training per iteration.
    pub rprop: RpropConfig,
    /// Seed of the first weights.
    pub seed: u64,
}

/// A fitted `Q(s, a)` over `actions` (each a vector, appended to the state as the network's
/// input).
#[derive(Debug, Clone, PartialEq)]
pub struct Nfq {
    net: Mlp,
    actions: Vec<Vec<f64>>,
}

impl Nfq {
    /// `Q(state, actions[a])`.
    pub fn q(&self, state: &[f64], a: usize) -> f64 {
        let mut x = state.to_vec();
        x.extend_from_slice(&self.actions[a]);
        self.net.eval(&x)
    }

    /// The greedy action's index and value at `state`.
    pub fn greedy(&self, state: &[f64]) -> (usize, f64) {
        (0..self.actions.len()).map(|a| (a, self.q(state, a))).fold(
            (0, f64::NEG_INFINITY),
            |best, c| if c.1 > best.1 { c } else { best },
        )
    }

    /// Runs fitted Q iteration on `data` for the action set `actions`.
    pub fn fit(data: &[DiscreteTransition], actions: Vec<Vec<f64>>, c: &NfqConfig) -> Self {
        let inputs_len = data.first().map_or(0, |t| t.state.len()) + actions[0].len();
        let mut q = Nfq {
            net: Mlp::new(inputs_len, &c.hidden, c.seed),
            actions,
        };
        let inputs: Vec<Vec<f64>> = data
            .iter()
            .map(|t| {
                let mut x = t.state.clone();
                x.extend_from_slice(&q.actions[t.action]);
                x
            })
            .collect();
        for _ in 0..c.iterations {
            let targets: Vec<f64> = data
                .iter()
                .map(|t| {
                    let next = if t.terminal {
                        0.0
                    } else {
                        q.greedy(&t.next_state).1
                    };
                    t.reward + c.gamma * next
                })
                .collect();
            rprop_fit(&mut q.net, &inputs, &targets, &c.rprop);
        }
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Backpropagation against central finite differences of the loss.
    #[test]
    fn the_gradient_matches_finite_differences() {
        let net = Mlp::new(3, &[5, 4], 7);
        let inputs: Vec<Vec<f64>> = (0..6)
            .map(|i| vec![0.3 * i as f64 - 0.7, (i as f64).sin(), 0.1 * i as f64])
            .collect();
        let targets: Vec<f64> = (0..6).map(|i| (i as f64 * 0.5).cos()).collect();
        let (_, grad) = net.loss_and_gradient(&inputs, &targets);
        let h = 1e-6;
        for k in 0..net.len() {
            let (mut up, mut down) = (net.clone(), net.clone());
            up.params[k] += h;
            down.params[k] -= h;
            let fd = (up.loss_and_gradient(&inputs, &targets).0
                - down.loss_and_gradient(&inputs, &targets).0)
                / (2.0 * h);
            assert!(
                (fd - grad[k]).abs() < 1e-7 * (1.0 + fd.abs()),
                "{k}: {fd} vs {}",
                grad[k]
            );
        }
    }

    /// A deterministic chain of 6 states (inputs i/5), actions left and right, reward 1 for
    /// stepping into the right end (terminal), 0 else; γ = 0.9. Exact value iteration gives
    /// `Q*`; NFQ on every (state, action) transition learns the greedy policy (always right) and
    /// `Q*` to within 0.01 (measured: below 1e-4).
    #[test]
    fn nfq_learns_a_chain_mdp_as_exact_value_iteration_does() {
        let (n, gamma) = (6usize, 0.9);
        let step = |s: usize, a: usize| -> (usize, f64, bool) {
            let next = if a == 1 { s + 1 } else { s.saturating_sub(1) };
            if next == n - 1 {
                (next, 1.0, true)
            } else {
                (next, 0.0, false)
            }
        };
        // Exact Q* by value iteration over the non-terminal states.
        let mut v = vec![0.0; n];
        for _ in 0..200 {
            let mut next_v = vec![0.0; n];
            for (s, nv) in next_v.iter_mut().enumerate().take(n - 1) {
                *nv = (0..2)
                    .map(|a| {
                        let (t, r, end) = step(s, a);
                        r + if end { 0.0 } else { gamma * v[t] }
                    })
                    .fold(f64::NEG_INFINITY, f64::max);
            }
            v = next_v;
        }
        let q_star = |s: usize, a: usize| {
            let (t, r, end) = step(s, a);
            r + if end { 0.0 } else { gamma * v[t] }
        };
        let x = |s: usize| vec![s as f64 / (n - 1) as f64];
        let data: Vec<DiscreteTransition> = (0..n - 1)
            .flat_map(|s| {
                (0..2).map(move |a| {
                    let (t, r, end) = step(s, a);
                    DiscreteTransition {
                        state: x(s),
                        action: a,
                        reward: r,
                        next_state: x(t),
                        terminal: end,
                    }
                })
            })
            .collect();
        let config = NfqConfig {
            gamma,
            iterations: 40,
            hidden: vec![8, 8],
            rprop: RpropConfig::default(),
            seed: 3,
        };
        let actions = vec![vec![-1.0], vec![1.0]];
        // One iteration only backs the reward up one step: far from the end Q is still ~0.
        let one = Nfq::fit(
            &data,
            actions.clone(),
            &NfqConfig {
                iterations: 1,
                ..config.clone()
            },
        );
        assert!((one.q(&x(0), 1) - q_star(0, 1)).abs() > 0.3);
        let q = Nfq::fit(&data, actions, &config);
        let mut worst: f64 = 0.0;
        for s in 0..n - 1 {
            assert_eq!(q.greedy(&x(s)).0, 1, "state {s}");
            for a in 0..2 {
                let (got, want) = (q.q(&x(s), a), q_star(s, a));
                worst = worst.max((got - want).abs());
                assert!(
                    (got - want).abs() < 0.01,
                    "Q({s}, {a}) = {got}, Q* = {want}"
                );
            }
        }
        eprintln!("largest |Q - Q*|: {worst:.4}");
    }
}
