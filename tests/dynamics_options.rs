//! The dynamics options (`state_inputs`, `planar_pose`, `linear_mean`, `intercept`) against
//! independent oracles: central finite differences of `predict` for the action gradients (of
//! the dynamics and of `Q`), the rotation symmetry of a heading-frame model of a
//! rotation-invariant robot, closed-form least squares for [`LinearMean::fit`], and a save/load
//! round trip of the model file.

use nalgebra::{DMatrix, DVector};
use pvi::data::transitions::Transitions;
use pvi::dynamics::{ActionMap, DynamicsFitConfig, DynamicsModel, LinearMean};
use pvi::gp::GpHyperparameters;
use pvi::model::{LearnedModel, Policy, RewardSpec};
use pvi::plan::Plan;
use pvi::policy::{ActionBox, QWorkspace};
use pvi::synthetic::{omni_drive_step, WHEEL_RPM_LIMIT};
use pvi::value::{ValueFunction, ValuePrior};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// Decision interval of the synthetic robot, seconds.
const DT: f64 = 0.5;
/// Finite-difference step on the wheel speeds, rpm (actions span ±3000 rpm).
const H: f64 = 0.5;

/// Body velocity `(vx, vy, ω)` of Robotino 3 geometry at constant wheel speeds (rpm): the
/// least-squares inverse of `m_i = k(−sin θ_i vx + cos θ_i vy + rb ω)`, written out here
/// independently of the library.
fn body_velocity(wheels: [f64; 3]) -> [f64; 3] {
    let (rb, rw, gear) = (0.175, 0.060, 32.0);
    let k = 60.0 * gear / (2.0 * PI * rw);
    let mut v = [0.0; 3];
    for (deg, m) in [60.0f64, 180.0, 300.0].iter().zip(wheels) {
        let a = deg.to_radians();
        v[0] += -a.sin() * m * 2.0 / (3.0 * k);
        v[1] += a.cos() * m * 2.0 / (3.0 * k);
        v[2] += m / (3.0 * rb * k);
    }
    v
}

fn random_action(rng: &mut ChaCha8Rng) -> [f64; 3] {
    [(); 3].map(|_| rng.random_range(-WHEEL_RPM_LIMIT..WHEEL_RPM_LIMIT))
}

/// `n` transitions of the synthetic robot with the state `(x, y, θ, vx, vy, ω)`: the velocity
/// part of `s` is the previous decision's (random), that of `s'` the body velocity the action
/// gives (with 1 % wheel slip); the pose moves by [`omni_drive_step`] plus odometry noise.
/// Headings cover the whole circle. (Noise-free data let the likelihood pick noise levels of
/// 1e-5 under signal deviations of 1e3, where round-off swamps any finite difference.)
fn robot_data(n: usize, seed: u64) -> Transitions {
    robot_data_with_headings(n, seed, -PI..PI)
}

/// [`robot_data`] with the starting headings drawn from `headings` (not wrapped).
fn robot_data_with_headings(n: usize, seed: u64, headings: std::ops::Range<f64>) -> Transitions {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = Transitions::new(6, 3);
    for _ in 0..n {
        let s = [
            rng.random_range(-0.2..1.2),
            rng.random_range(-0.3..0.3),
            rng.random_range(headings.clone()),
            rng.random_range(-0.8..0.8),
            rng.random_range(-0.8..0.8),
            rng.random_range(-1.0..1.0),
        ];
        let a = random_action(&mut rng);
        // Measurement noise like the simulator's defaults: 1 mm and 0.002 rad on the pose,
        // 1 % of the wheel speed on the velocity.
        let pose = omni_drive_step([s[0], s[1], s[2]], a, DT);
        let slip = a.map(|m| m * (1.0 + 0.01 * rng.random_range(-1.7..1.7)));
        let v = body_velocity(slip);
        let mut noise = |std: f64| std * rng.random_range(-1.7..1.7);
        let next = [
            pose[0] + noise(1e-3),
            pose[1] + noise(1e-3),
            pose[2] + noise(2e-3),
            v[0],
            v[1],
            v[2],
        ];
        data.push(&s, &a, &next).unwrap();
    }
    data
}

fn random_state(rng: &mut ChaCha8Rng) -> [f64; 6] {
    [
        rng.random_range(-0.2..1.2),
        rng.random_range(-0.3..0.3),
        rng.random_range(-PI..PI),
        rng.random_range(-0.8..0.8),
        rng.random_range(-0.8..0.8),
        rng.random_range(-1.0..1.0),
    ]
}

/// Every combination of the four options; `state_inputs` all, the velocity block (as in
/// `config/robotino.toml`) or a permuted subset that includes position and velocity entries.
fn combinations() -> Vec<(String, DynamicsFitConfig)> {
    let mut out = Vec::new();
    for linear_mean in [false, true] {
        for intercept in [true, false] {
            for state_inputs in [None, Some(vec![3, 4, 5]), Some(vec![5, 0, 3])] {
                for planar_pose in [None, Some([0, 1, 2])] {
                    let label = format!(
                        "linear_mean={linear_mean} intercept={intercept} \
                         state_inputs={state_inputs:?} planar_pose={planar_pose:?}"
                    );
                    out.push((
                        label,
                        DynamicsFitConfig {
                            restarts: 1,
                            max_iterations: 100,
                            state_inputs: state_inputs.clone(),
                            linear_mean,
                            intercept,
                            planar_pose,
                            ..Default::default()
                        },
                    ));
                }
            }
        }
    }
    // The robot config's set-up with the GPs seeing the body twist instead of the wheels.
    for linear_mean in [false, true] {
        out.push((
            format!("linear_mean={linear_mean} state_inputs=[3, 4, 5] planar_pose action_map=body-twist"),
            DynamicsFitConfig {
                restarts: 1,
                max_iterations: 100,
                state_inputs: Some(vec![3, 4, 5]),
                linear_mean,
                intercept: false,
                planar_pose: Some([0, 1, 2]),
                action_map: Some(ActionMap::Matrix(body_twist_rows())),
                ..Default::default()
            },
        ));
    }
    // ... and seeing the commanded change of the body velocity (twist minus the state's
    // velocity), with the linear mean's action terms saturating or not.
    for saturating_mean in [false, true] {
        out.push((
            format!(
                "linear_mean state_inputs=[3, 4, 5] planar_pose action_map=body-twist \
                 action_relative_to=[3, 4, 5] saturating_mean={saturating_mean}"
            ),
            DynamicsFitConfig {
                restarts: 1,
                max_iterations: 100,
                state_inputs: Some(vec![3, 4, 5]),
                linear_mean: true,
                intercept: false,
                planar_pose: Some([0, 1, 2]),
                action_map: Some(ActionMap::Matrix(body_twist_rows())),
                action_relative_to: Some(vec![3, 4, 5]),
                saturating_mean,
                ..Default::default()
            },
        ));
    }
    // ... with the variances conditioned on 12 of the transitions (the tests fit 30).
    let mut subset = out.last().cloned().expect("a combination");
    subset.0.push_str(" variance_points=12");
    subset.1.variance_points = 12;
    out.push(subset);
    out
}

/// The wheel → body-twist matrix of [`body_velocity`], one row per twist component.
fn body_twist_rows() -> Vec<Vec<f64>> {
    let columns: Vec<[f64; 3]> = (0..3)
        .map(|c| {
            let mut e = [0.0; 3];
            e[c] = 1.0;
            body_velocity(e)
        })
        .collect();
    (0..3)
        .map(|r| (0..3).map(|c| columns[c][r]).collect())
        .collect()
}

/// The GP's action inputs for action `a`: `M a` when the model maps its actions.
/// minus the state entries it is relative to.
fn gp_action(model: &DynamicsModel, s: &[f64], a: &[f64]) -> Vec<f64> {
    let mut x = match model.action_map() {
        None => a.to_vec(),
        Some(m) => {
            let da = a.len();
            (0..da)
                .map(|r| (0..da).map(|c| m[r * da + c] * a[c]).sum())
                .collect()
        }
    };
    if let Some(rel) = model.action_relative_to() {
        for (x, d) in x.iter_mut().zip(rel) {
            *x -= s[*d];
        }
    }
    x
}

fn predict(model: &DynamicsModel, s: &[f64], a: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut ws = model.workspace();
    let ds = model.state_dim();
    let (mut mean, mut var) = (vec![0.0; ds], vec![0.0; ds]);
    model.predict(s, a, &mut ws, &mut mean, &mut var);
    (mean, var)
}

/// Fourth-order central difference of every output of `f` at 0 with step `h`:
/// `(8 (f(h) − f(−h)) − (f(2h) − f(−2h))) / 12h`, error `O(h⁴)`. Fitted action lengthscales
/// can sit at the lower bound (0.05 of the data's spread, ~85 rpm), where the second-order
/// difference with h = 0.5 rpm would already err by ~1e-5 relative.
fn difference(mut f: impl FnMut(f64) -> Vec<f64>, h: f64) -> Vec<f64> {
    let (p1, m1, p2, m2) = (f(h), f(-h), f(2.0 * h), f(-2.0 * h));
    (0..p1.len())
        .map(|j| (8.0 * (p1[j] - m1[j]) - (p2[j] - m2[j])) / (12.0 * h))
        .collect()
}

/// Bound on the error of [`difference`] from an evaluation error of at most `delta`.
fn difference_noise(delta: f64, h: f64) -> f64 {
    18.0 * delta / (12.0 * h)
}

fn close(a: f64, b: f64, rel: f64, abs: f64) -> bool {
    (a - b).abs() <= rel * (a.abs() + b.abs()) + abs
}

/// A generous estimate of the floating-point error of each predicted mean and variance entry:
/// `c ε` times the magnitudes that are summed (`Σ_i |α_i k_i|`, the linear mean's terms and
/// `s_j` for the mean, `σf²` for `σf² − |L⁻¹k|²`), `c = 4√n`. A GP without a linear mean that
/// emulates a linear response can have `σf` in the hundreds and cancel heavily, so a central
/// difference over 1 rpm carries an error far above `ε |mean|`.
fn roundoff(model: &DynamicsModel, s: &[f64], a: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let x: Vec<f64> = model
        .state_inputs()
        .iter()
        .map(|d| s[*d])
        .chain(gp_action(model, s, a))
        .collect();
    let (mut dm, mut dv) = (Vec::new(), Vec::new());
    for (j, m) in model.dims().iter().enumerate() {
        let gp = &m.gp;
        let c = 4.0 * (gp.len() as f64).sqrt() * f64::EPSILON;
        let summed: f64 = gp
            .inputs()
            .chunks(x.len())
            .zip(gp.alpha().iter())
            .map(|(row, alpha)| (alpha * gp.kernel().eval(&x, row)).abs())
            .sum();
        let prior = m.mean.as_ref().map_or(0.0, |l| {
            l.bias.abs()
                + l.weights
                    .iter()
                    .zip(&x)
                    .map(|(w, v)| (w * v).abs())
                    .sum::<f64>()
        });
        dm.push(c * (summed + prior + s[j].abs()));
        dv.push(c * gp.hyperparameters().signal_std.powi(2));
    }
    if let Some([px, py, _]) = model.planar_pose() {
        for d in [&mut dm, &mut dv] {
            let both = d[px] + d[py];
            d[px] = both;
            d[py] = both;
        }
    }
    (dm, dv)
}

/// `predict_with_action_gradient` against `predict` (values) and against central differences
/// of `predict` (action gradients of the mean and of the variance).
fn check_action_gradients(model: &DynamicsModel, s: &[f64], a: [f64; 3], label: &str) {
    let (ds, da) = (model.state_dim(), model.action_dim());
    let mut ws = model.workspace();
    let (mut mean, mut var) = (vec![0.0; ds], vec![0.0; ds]);
    let (mut d_mean, mut d_var) = (vec![0.0; ds * da], vec![0.0; ds * da]);
    model.predict_with_action_gradient(
        s,
        &a,
        &mut ws,
        &mut mean,
        &mut var,
        &mut d_mean,
        &mut d_var,
    );
    let (mean0, var0) = predict(model, s, &a);
    let (err_mean, err_var) = roundoff(model, s, &a);
    for j in 0..ds {
        assert!(
            close(mean[j], mean0[j], 1e-13, 1e-15),
            "{label}: mean[{j}] {} vs predict {}",
            mean[j],
            mean0[j]
        );
        assert!(
            close(var[j], var0[j], 1e-12, 1e-18),
            "{label}: var[{j}] {} vs predict {}",
            var[j],
            var0[j]
        );
    }
    for c in 0..da {
        let shifted = |d: f64| {
            let mut b = a;
            b[c] += d;
            b
        };
        let fd_mean = difference(|d| predict(model, s, &shifted(d)).0, H);
        let fd_var = difference(|d| predict(model, s, &shifted(d)).1, H);
        for j in 0..ds {
            let g = d_mean[j * da + c];
            assert!(
                close(fd_mean[j], g, 1e-5, difference_noise(err_mean[j], H)),
                "{label}: s {s:?} a {a:?}: d mean[{j}] / d a[{c}]: analytic {g:e}, fd {:e}",
                fd_mean[j]
            );
            let clamped = [-2.0, -1.0, 0.0, 1.0, 2.0]
                .iter()
                .any(|d| predict(model, s, &shifted(d * H)).1[j] <= 0.0);
            if clamped {
                continue; // clamped at zero: no derivative to compare
            }
            let g = d_var[j * da + c];
            assert!(
                close(fd_var[j], g, 1e-5, difference_noise(err_var[j], H)),
                "{label}: s {s:?} a {a:?}: d var[{j}] / d a[{c}]: analytic {g:e}, fd {:e} \
                 (var {})",
                fd_var[j],
                var[j]
            );
        }
    }
}

#[test]
fn action_gradients_match_finite_differences_for_every_option_combination() {
    let data = robot_data(30, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let points: Vec<([f64; 6], [f64; 3])> = (0..4)
        .map(|_| (random_state(&mut rng), random_action(&mut rng)))
        .chain([([0.3, -0.1, 0.4, 0.2, -0.1, 0.3], [0.0; 3])])
        .collect();
    for (label, config) in combinations() {
        let model = DynamicsModel::fit(&data, &config).unwrap();
        let expect_inputs = config.state_inputs.clone().unwrap_or((0..6).collect());
        assert_eq!(model.state_inputs(), &expect_inputs[..], "{label}");
        assert_eq!(model.planar_pose(), config.planar_pose, "{label}");
        for m in model.dims() {
            assert_eq!(m.gp.input_dim(), expect_inputs.len() + 3, "{label}");
            assert_eq!(m.mean.is_some(), config.linear_mean, "{label}");
            if let (Some(mean), false) = (&m.mean, config.intercept) {
                assert_eq!(
                    mean.bias, 0.0,
                    "{label}: no intercept but bias {}",
                    mean.bias
                );
            }
        }
        for (s, a) in &points {
            check_action_gradients(&model, s, *a, &label);
        }
    }
}

/// Rotates `(x, y)` by `phi`.
fn rotate(v: [f64; 2], phi: f64) -> [f64; 2] {
    let (s, c) = phi.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

#[test]
fn planar_pose_predictions_rotate_with_the_heading() {
    // The synthetic robot is rotation invariant: its displacement in its own frame depends on
    // the wheel speeds only. With θ (and the position) left out of the GP inputs, a
    // heading-frame model must predict, at θ + π/2, the displacement at θ turned by π/2, with
    // the x and y variances swapped; a world-frame model predicts the same displacement at
    // both headings, which is wrong at one of them at least.
    let data = robot_data(30, 21);
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    for linear_mean in [false, true] {
        let config = |planar_pose| DynamicsFitConfig {
            restarts: 1,
            max_iterations: 100,
            state_inputs: Some(vec![3, 4, 5]),
            linear_mean,
            intercept: false,
            planar_pose,
            ..Default::default()
        };
        let planar = DynamicsModel::fit(&data, &config(Some([0, 1, 2]))).unwrap();
        let world = DynamicsModel::fit(&data, &config(None)).unwrap();
        let mut worst_truth_error: f64 = 0.0;
        for _ in 0..6 {
            let s = random_state(&mut rng);
            let a = random_action(&mut rng);
            let mut turned = s;
            turned[2] += FRAC_PI_2;
            // Elsewhere as well: the position is not an input either.
            turned[0] += 0.37;
            turned[1] -= 0.21;
            let (m1, v1) = predict(&planar, &s, &a);
            let (m2, v2) = predict(&planar, &turned, &a);
            let d1 = [m1[0] - s[0], m1[1] - s[1]];
            let d2 = [m2[0] - turned[0], m2[1] - turned[1]];
            let expected = rotate(d1, FRAC_PI_2);
            let scale = d1[0].hypot(d1[1]).max(1e-3);
            for k in 0..2 {
                assert!(
                    (d2[k] - expected[k]).abs() <= 1e-9 * scale,
                    "linear_mean={linear_mean} s {s:?} a {a:?}: displacement at θ+π/2 {d2:?}, \
                     expected {expected:?} (at θ {d1:?})"
                );
            }
            assert!(close(v2[0], v1[1], 1e-9, 1e-18), "{v1:?} vs {v2:?}");
            assert!(close(v2[1], v1[0], 1e-9, 1e-18), "{v1:?} vs {v2:?}");
            // Heading change and velocities do not depend on the pose at all.
            for j in 2..6 {
                let (dj1, dj2) = (m1[j] - s[j], m2[j] - turned[j]);
                assert!(close(dj1, dj2, 1e-12, 1e-15), "dim {j}: {dj1} vs {dj2}");
                assert!(
                    close(v1[j], v2[j], 1e-12, 1e-18),
                    "dim {j}: {v1:?} vs {v2:?}"
                );
            }
            // Against the ground truth, at both headings.
            for (state, m) in [(&s, &m1), (&turned, &m2)] {
                let truth = omni_drive_step([state[0], state[1], state[2]], a, DT);
                let e = (m[0] - truth[0]).hypot(m[1] - truth[1]);
                worst_truth_error = worst_truth_error.max(e);
            }
            // The world-frame model cannot turn its prediction with the heading.
            let (w1, _) = predict(&world, &s, &a);
            let (w2, _) = predict(&world, &turned, &a);
            let wd1 = [w1[0] - s[0], w1[1] - s[1]];
            let wd2 = [w2[0] - turned[0], w2[1] - turned[1]];
            assert!(
                (wd1[0] - wd2[0]).abs() < 1e-12 && (wd1[1] - wd2[1]).abs() < 1e-12,
                "world-frame model without θ input: {wd1:?} vs {wd2:?}"
            );
        }
        // 30 transitions over ±3000 rpm: a sanity bound, the symmetry above is the oracle.
        assert!(
            worst_truth_error < 0.1,
            "linear_mean={linear_mean}: heading-frame prediction {worst_truth_error} m off the truth"
        );
        eprintln!(
            "linear_mean={linear_mean}: worst position error vs truth {worst_truth_error:.4} m"
        );
    }
}

#[test]
fn a_heading_reported_wrapped_fits_as_the_true_turn() {
    // A plant reports its heading wrapped to (−π, π]: a robot turning past ±π shows a change
    // of about ∓2π. The heading-frame model must see the true turn, so the same transitions with
    // their headings wrapped (oracle: the unwrapped ones, whose changes are the true turns) fit
    // the same model (to the rounding of the changes, which moves the fitted hyperparameters a
    // little; without the wrap the heading is off by about a radian).
    let unwrapped = robot_data_with_headings(30, 23, PI - 0.6..PI + 0.6);
    let mut wrapped = Transitions::new(6, 3);
    let wrap = |a: f64| a.sin().atan2(a.cos());
    let mut crossings = 0;
    for i in 0..unwrapped.len() {
        let (mut s, a) = (unwrapped.state(i).to_vec(), unwrapped.action(i));
        let mut next = unwrapped.next_state(i).to_vec();
        if (s[2] > PI) != (next[2] > PI) {
            crossings += 1;
        }
        s[2] = wrap(s[2]);
        next[2] = wrap(next[2]);
        wrapped.push(&s, a, &next).unwrap();
    }
    assert!(crossings >= 5, "only {crossings} transitions turn past ±π");
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    // Every heading-frame combination whose GP inputs leave the heading out (as a heading in
    // the inputs is wrapped too, the two fits would differ there by design).
    let planar = combinations().into_iter().filter(|(_, c)| {
        c.planar_pose.is_some() && c.state_inputs.as_ref().is_some_and(|i| !i.contains(&2))
    });
    for (name, config) in planar {
        let truth = DynamicsModel::fit(&unwrapped, &config).unwrap();
        let model = DynamicsModel::fit(&wrapped, &config).unwrap();
        for _ in 0..4 {
            let (s, a) = (random_state(&mut rng), random_action(&mut rng));
            let (m1, v1) = predict(&truth, &s, &a);
            let (m2, v2) = predict(&model, &s, &a);
            for j in 0..6 {
                assert!(
                    close(m1[j], m2[j], 1e-4, 1e-9),
                    "{name} dim {j}: {m1:?} vs {m2:?}"
                );
                assert!(
                    close(v1[j], v2[j], 1e-3, 1e-12),
                    "{name} dim {j}: {v1:?} vs {v2:?}"
                );
            }
        }
    }
}

/// Row-major `n × dim` inputs with entries of different scales.
fn linear_inputs(n: usize, dim: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scales = [1.0, 3000.0, 0.01, 5.0, 100.0];
    (0..n * dim)
        .map(|i| scales[(i % dim) % scales.len()] * rng.random_range(-1.0..1.0) + 0.3)
        .collect()
}

#[test]
fn linear_mean_recovers_exact_linear_data() {
    let (n, dim) = (20, 4);
    let w_true = [0.3, -1.2e-3, 20.0, 0.05];
    let b_true = 0.7;
    let x = linear_inputs(n, dim, 31);
    let dot = |row: &[f64]| row.iter().zip(&w_true).map(|(a, b)| a * b).sum::<f64>();
    let y: Vec<f64> = x.chunks(dim).map(|r| dot(r) + b_true).collect();
    // Oracle: ordinary least squares on [x, 1] by SVD.
    let a = DMatrix::from_fn(
        n,
        dim + 1,
        |i, d| if d < dim { x[i * dim + d] } else { 1.0 },
    );
    let ols = a
        .clone()
        .svd(true, true)
        .solve(&DVector::from_vec(y.clone()), 1e-14)
        .unwrap();
    let fitted = LinearMean::fit(&x, dim, &y, 0.0, true);
    for d in 0..dim {
        assert!(
            close(fitted.weights[d], w_true[d], 1e-8, 1e-14),
            "w[{d}] {} vs true {}",
            fitted.weights[d],
            w_true[d]
        );
        assert!(close(fitted.weights[d], ols[d], 1e-8, 1e-14));
    }
    assert!(
        close(fitted.bias, b_true, 1e-8, 1e-12),
        "bias {}",
        fitted.bias
    );
    assert!(close(fitted.bias, ols[dim], 1e-8, 1e-12));
    // eval is wᵀx + b.
    for (row, target) in x.chunks(dim).zip(&y) {
        assert!(close(fitted.eval(row), *target, 1e-9, 1e-12));
    }

    // Through the origin, without an intercept: the weights, and a bias of exactly zero.
    let y0: Vec<f64> = x.chunks(dim).map(dot).collect();
    let fitted = LinearMean::fit(&x, dim, &y0, 0.0, false);
    assert_eq!(fitted.bias, 0.0);
    for (d, (w, truth)) in fitted.weights.iter().zip(w_true).enumerate() {
        assert!(
            close(*w, truth, 1e-8, 1e-14),
            "no intercept: w[{d}] {w} vs true {truth}"
        );
    }
    // Data with an offset fitted without an intercept still has bias 0 (the offset is not
    // absorbed by a bias term).
    let fitted = LinearMean::fit(&x, dim, &y, 0.0, false);
    assert_eq!(fitted.bias, 0.0);
}

#[test]
fn linear_mean_ridge_matches_the_closed_form() {
    // The documented objective: Σ (y − b − wᵀx)² + ridge · n · Σ_d (w_d s_d)², with s_d the
    // spread of column d (about its mean with an intercept, about 0 without), b unpenalised.
    // Its normal equations on [x, 1] are the oracle.
    let (n, dim) = (25, 3);
    let x = linear_inputs(n, dim, 41);
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let y: Vec<f64> = x
        .chunks(dim)
        .map(|r| 0.5 * r[0] - 2e-4 * r[1] + 30.0 * r[2] + 0.2 + rng.random_range(-0.1..0.1))
        .collect();
    for intercept in [true, false] {
        for ridge in [1e-3, 0.05, 1.0] {
            let cols = dim + usize::from(intercept);
            let a = DMatrix::from_fn(n, cols, |i, d| if d < dim { x[i * dim + d] } else { 1.0 });
            let mut gram = a.transpose() * &a;
            for d in 0..dim {
                let col = (0..n).map(|i| x[i * dim + d]);
                let centre = if intercept {
                    col.clone().sum::<f64>() / n as f64
                } else {
                    0.0
                };
                let spread2 = col.map(|v| (v - centre).powi(2)).sum::<f64>() / n as f64;
                gram[(d, d)] += ridge * n as f64 * spread2;
            }
            let theta = gram
                .lu()
                .solve(&(a.transpose() * DVector::from_vec(y.clone())))
                .unwrap();
            let fitted = LinearMean::fit(&x, dim, &y, ridge, intercept);
            for d in 0..dim {
                assert!(
                    close(fitted.weights[d], theta[d], 1e-8, 1e-14),
                    "intercept={intercept} ridge={ridge}: w[{d}] {} vs oracle {}",
                    fitted.weights[d],
                    theta[d]
                );
            }
            let b = if intercept { theta[dim] } else { 0.0 };
            assert!(
                close(fitted.bias, b, 1e-8, 1e-12),
                "intercept={intercept} ridge={ridge}: bias {} vs oracle {b}",
                fitted.bias
            );
        }
    }
}

/// A learned model with a policy on the 6-D robot state, like `pvi::synthetic::robot_model`
/// but with the given dynamics: spread support points, a smooth value guess, random stored
/// actions, the 1 m forward reward with heading and velocity terms.
fn model_with_policy(dynamics: DynamicsModel, seed: u64) -> LearnedModel {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let lo = [-0.3, -0.3, -0.4, -0.8, -0.8, -1.0];
    let hi = [1.3, 0.3, 0.4, 0.8, 0.8, 1.0];
    let n = 150;
    let mut support = Vec::with_capacity(n * 6);
    for _ in 0..n {
        for d in 0..6 {
            support.push(rng.random_range(lo[d]..hi[d]));
        }
    }
    let hyper = GpHyperparameters {
        lengthscales: vec![0.12, 0.12, 0.3, 0.4, 0.4, 1.0],
        signal_std: 1.0,
        noise_std: 0.1,
    };
    // The learner's default prior (the average), so the round-off bound covers its terms too.
    let prior = ValuePrior::Average { mass: 0.01 };
    let mut value = ValueFunction::new(6, 3, support, hyper, prior).unwrap();
    let values: Vec<f64> = (0..value.len())
        .map(|i| {
            let p = value.support_point(i);
            1.5 * (-((p[0] - 1.0).powi(2) + p[1].powi(2)) / (2.0 * 0.4f64.powi(2))).exp()
        })
        .collect();
    let actions: Vec<f64> = (0..value.len() * 3)
        .map(|_| rng.random_range(-WHEEL_RPM_LIMIT..WHEEL_RPM_LIMIT))
        .collect();
    value.set_values(&values).unwrap();
    value.set_actions(&actions).unwrap();
    let reward_spec = RewardSpec {
        goal: vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        weights: vec![1.0, 1.0, 0.5, 0.5, 0.5, 0.0],
        cost_width: 0.25,
        // A two-width reward, so that the gradient checks cover its sum.
        precision: Some(pvi::model::PrecisionTerm {
            cost_width: 0.1,
            share: 0.5,
        }),
    };
    let reward = reward_spec.to_reward().unwrap();
    LearnedModel {
        version: 7,
        dynamics,
        policy: Some(Policy {
            reward_spec,
            reward,
            action_box: ActionBox {
                lo: vec![-WHEEL_RPM_LIMIT; 3],
                hi: vec![WHEEL_RPM_LIMIT; 3],
            },
            plan: Plan::Discounted { gamma: 0.5, value },
        }),
    }
}

/// The error of one `Q(s, a)` evaluation that the dynamics' round-off ([`roundoff`]) causes:
/// `Σ_j |∂Q/∂m_j| δm_j + |∂Q/∂σ²_j| δσ²_j` (from the closed-form expectations' gradients at
/// the predicted next state in `ws`), plus a few ulps of `Q`.
fn q_roundoff(model: &LearnedModel, s: &[f64], a: &[f64], ws: &QWorkspace) -> f64 {
    let policy = model.policy.as_ref().unwrap();
    let ds = model.dynamics.state_dim();
    let (mean, var) = (ws.next_mean().to_vec(), ws.next_var().to_vec());
    let (mut rm, mut rv, mut vm, mut vv) =
        (vec![0.0; ds], vec![0.0; ds], vec![0.0; ds], vec![0.0; ds]);
    let r = policy.reward.expect(&mean, &var, &mut rm, &mut rv);
    let Plan::Discounted { gamma, value } = &policy.plan else {
        panic!("model_with_policy builds a discounted plan");
    };
    let v = value.expect(&mean, &var, &mut vm, &mut vv);
    let (err_mean, err_var) = roundoff(&model.dynamics, s, a);
    let mut err = 16.0 * f64::EPSILON * (r.abs() + gamma * v.abs());
    for j in 0..ds {
        err += (rm[j] + gamma * vm[j]).abs() * err_mean[j];
        err += (rv[j] + gamma * vv[j]).abs() * err_var[j];
    }
    err
}

/// States near the path of the 1 m forward task (where Q is far from zero) and some actions.
fn q_points(seed: u64) -> Vec<([f64; 6], [f64; 3])> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..4)
        .map(|_| {
            let s = [
                rng.random_range(0.3..0.9),
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.5..0.5),
            ];
            let a = [(); 3].map(|_| rng.random_range(-1500.0..1500.0));
            (s, a)
        })
        .collect()
}

#[test]
fn q_gradient_matches_finite_differences_with_every_option_combination() {
    let data = robot_data(30, 51);
    for (i, (label, config)) in combinations().into_iter().enumerate() {
        let dynamics = DynamicsModel::fit(&data, &config).unwrap();
        let model = model_with_policy(dynamics, 52 + i as u64);
        let q = model.action_value(0).unwrap();
        let mut ws = QWorkspace::new(&model.dynamics);
        let mut grad = [0.0; 3];
        let mut largest: f64 = 0.0;
        for (s, a) in q_points(53 + i as u64) {
            let value = q.eval_with_gradient(&s, &a, &mut ws, &mut grad);
            let plain = q.eval(&s, &a, &mut ws);
            assert!(
                close(value, plain, 1e-13, 1e-15),
                "{label}: {value} vs {plain}"
            );
            let err_q = q_roundoff(&model, &s, &a, &ws);
            for c in 0..3 {
                let fd = difference(
                    |d| {
                        let mut b = a;
                        b[c] += d;
                        vec![q.eval(&s, &b, &mut ws)]
                    },
                    H,
                )[0];
                assert!(
                    close(fd, grad[c], 1e-5, difference_noise(err_q, H)),
                    "{label}: s {s:?} a {a:?}: dQ/da{c}: analytic {:e}, fd {fd:e}",
                    grad[c]
                );
                largest = largest.max(grad[c].abs());
            }
        }
        // The check is not vacuous: Q responds to the wheels at these states.
        assert!(largest > 1e-6, "{label}: largest |dQ/da| {largest:e}");
    }
}

#[test]
fn model_file_round_trips_with_every_option_combination() {
    let data = robot_data(30, 61);
    let dir = std::env::temp_dir().join(format!("pvi-dynamics-options-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (i, (label, config)) in combinations().into_iter().enumerate() {
        let dynamics = DynamicsModel::fit(&data, &config).unwrap();
        let model = model_with_policy(dynamics, 62 + i as u64);
        let path = dir.join(format!("model-{i}.json"));
        model.save_json(&path).unwrap();
        let loaded = LearnedModel::load_json(&path).unwrap();
        assert_eq!(model.to_file(), loaded.to_file(), "{label}");
        assert_eq!(loaded.version, 7);
        assert_eq!(
            loaded.dynamics.state_inputs(),
            model.dynamics.state_inputs(),
            "{label}"
        );
        assert_eq!(loaded.dynamics.planar_pose(), config.planar_pose, "{label}");
        assert_eq!(
            loaded.dynamics.action_map(),
            model.dynamics.action_map(),
            "{label}"
        );
        assert_eq!(
            model.dynamics.action_map().is_some(),
            config.action_map.is_some(),
            "{label}"
        );
        assert_eq!(
            loaded.dynamics.action_relative_to(),
            config.action_relative_to.as_deref(),
            "{label}"
        );
        assert_eq!(
            loaded.dynamics.variance_subset(),
            model.dynamics.variance_subset(),
            "{label}"
        );
        assert_eq!(
            model.dynamics.variance_subset().map(<[usize]>::len),
            (config.variance_points > 0).then_some(config.variance_points),
            "{label}"
        );
        if config.saturating_mean {
            assert!(
                model.dynamics.dims().iter().all(|d| d
                    .mean
                    .as_ref()
                    .is_some_and(|m| m.saturation.as_ref().is_some_and(|s| s.len() == 3))),
                "{label}: every dimension's mean saturates in the 3 action inputs"
            );
        }
        for (a, b) in model.dynamics.dims().iter().zip(loaded.dynamics.dims()) {
            assert_eq!(a.mean, b.mean, "{label}");
        }
        let (q1, q2) = (
            model.action_value(0).unwrap(),
            loaded.action_value(0).unwrap(),
        );
        let (mut w1, mut w2) = (
            QWorkspace::new(&model.dynamics),
            QWorkspace::new(&loaded.dynamics),
        );
        let (mut g1, mut g2) = ([0.0; 3], [0.0; 3]);
        for (s, a) in q_points(63 + i as u64) {
            let (v1, v2) = (q1.eval(&s, &a, &mut w1), q2.eval(&s, &a, &mut w2));
            assert_eq!(v1.to_bits(), v2.to_bits(), "{label}: Q {v1} vs loaded {v2}");
            let (v1, v2) = (
                q1.eval_with_gradient(&s, &a, &mut w1, &mut g1),
                q2.eval_with_gradient(&s, &a, &mut w2, &mut g2),
            );
            assert_eq!(v1.to_bits(), v2.to_bits(), "{label}");
            assert_eq!(g1.map(f64::to_bits), g2.map(f64::to_bits), "{label}");
            let (p1, p2) = (
                predict(&model.dynamics, &s, &a),
                predict(&loaded.dynamics, &s, &a),
            );
            assert_eq!(p1, p2, "{label}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `action_map = "body-twist"` in the robot config resolves to the drive geometry's wheel →
/// body map (checked against this file's closed form), and is refused for a task without an
/// omni-drive, naming the key.
#[test]
fn the_body_twist_action_map_is_the_drive_geometry() {
    use pvi::config::ConfigError;
    use pvi::learn::RunConfig;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let robot: RunConfig = pvi::config::load(&dir.join("robotino.toml"), &[]).unwrap();
    let learner = pvi::learn::run::learner_config_for_seed(&robot, 3);
    let Some(ActionMap::Matrix(rows)) = learner.dynamics.action_map else {
        panic!("not resolved: {:?}", learner.dynamics.action_map);
    };
    for (r, (got, want)) in rows.iter().zip(body_twist_rows()).enumerate() {
        for c in 0..3 {
            assert!(
                close(got[c], want[c], 1e-12, 1e-18),
                "row {r} column {c}: {} vs {}",
                got[c],
                want[c]
            );
        }
    }
    let e = pvi::config::load::<RunConfig>(
        &dir.join("mountain-car.toml"),
        &["learner.dynamics.action_map=\"body-twist\"".into()],
    )
    .unwrap_err();
    assert!(
        matches!(&e, ConfigError::Invalid { key, .. } if key == "learner.dynamics.action_map"),
        "{e:?}"
    );
    let e = pvi::config::load::<RunConfig>(
        &dir.join("robotino.toml"),
        &["learner.dynamics.action_map=[[1.0, 0.0], [0.0, 1.0]]".into()],
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("learner.dynamics.action_map") && e.to_string().contains("3 rows"),
        "{e}"
    );
}

/// A model file whose action map has the wrong size or is all zeros is refused, naming the
/// field; the map is what the predictions use (dropping it changes them).
#[test]
fn a_damaged_action_map_in_the_model_file_is_refused() {
    let config = combinations().pop().unwrap().1;
    let model = model_with_policy(
        DynamicsModel::fit(&robot_data(30, 71), &config).unwrap(),
        72,
    );
    let base: serde_json::Value = serde_json::from_slice(&model.to_json_bytes()).unwrap();
    type Edit = fn(&mut serde_json::Value);
    let edits: [(&str, Edit); 2] = [
        ("one entry short", |m| {
            m.as_array_mut().unwrap().pop();
        }),
        ("all zeros", |m| {
            for v in m.as_array_mut().unwrap() {
                *v = 0.0.into();
            }
        }),
    ];
    for (what, edit) in edits {
        let mut v = base.clone();
        edit(&mut v["training"]["action_map"]);
        let e = LearnedModel::from_json_bytes(&serde_json::to_vec(&v).unwrap(), "edited")
            .err()
            .unwrap_or_else(|| panic!("{what}: accepted"));
        assert!(e.to_string().contains("training.action_map"), "{what}: {e}");
    }
    // Without the map the same inputs predict differently: the map is not decoration.
    let mut v = base;
    v["training"].as_object_mut().unwrap().remove("action_map");
    let unmapped =
        LearnedModel::from_json_bytes(&serde_json::to_vec(&v).unwrap(), "edited").unwrap();
    let (s, a) = ([0.1, 0.0, 0.2, 0.3, -0.1, 0.2], [1200.0, -800.0, 400.0]);
    let (m1, _) = predict(&model.dynamics, &s, &a);
    let (m2, _) = predict(&unmapped.dynamics, &s, &a);
    assert!(
        m1.iter().zip(&m2).any(|(x, y)| (x - y).abs() > 1e-6),
        "{m1:?} vs {m2:?}"
    );
}

/// A model file whose variance subset names a transition twice or one past the data is
/// refused, naming the field; the subset is what the variances use (dropping it changes them).
#[test]
fn a_damaged_variance_subset_in_the_model_file_is_refused() {
    let config = combinations().pop().unwrap().1;
    assert_eq!(config.variance_points, 12);
    let model = model_with_policy(
        DynamicsModel::fit(&robot_data(30, 73), &config).unwrap(),
        74,
    );
    let base: serde_json::Value = serde_json::from_slice(&model.to_json_bytes()).unwrap();
    type Edit = fn(&mut serde_json::Value);
    let edits: [(&str, Edit); 3] = [
        ("a repeated entry", |m| {
            let first = m[0].clone();
            m.as_array_mut().unwrap().push(first);
        }),
        ("an entry past the data", |m| m[3] = 30.into()),
        ("empty", |m| m.as_array_mut().unwrap().clear()),
    ];
    for (what, edit) in edits {
        let mut v = base.clone();
        edit(&mut v["training"]["variance_subset"]);
        let e = LearnedModel::from_json_bytes(&serde_json::to_vec(&v).unwrap(), "edited")
            .err()
            .unwrap_or_else(|| panic!("{what}: accepted"));
        assert!(
            e.to_string().contains("training.variance_subset"),
            "{what}: {e}"
        );
    }
    let mut v = base;
    v["training"]
        .as_object_mut()
        .unwrap()
        .remove("variance_subset");
    let full = LearnedModel::from_json_bytes(&serde_json::to_vec(&v).unwrap(), "edited").unwrap();
    let (s, a) = ([0.1, 0.0, 0.2, 0.3, -0.1, 0.2], [1200.0, -800.0, 400.0]);
    let (m1, v1) = predict(&model.dynamics, &s, &a);
    let (m2, v2) = predict(&full.dynamics, &s, &a);
    for j in 0..6 {
        assert!(
            (m1[j] - m2[j]).abs() <= 1e-9 * m2[j].abs().max(1e-6),
            "mean {j}"
        );
        assert!(
            v1[j] >= v2[j] - 1e-15,
            "variance {j}: {} < {}",
            v1[j],
            v2[j]
        );
    }
    assert!(
        v1.iter().zip(&v2).any(|(x, y)| x - y > 1e-12),
        "the subset's variances equal the full data's: {v1:?} {v2:?}"
    );
}
