//! The GP core against scikit-learn: log marginal likelihood, its gradient, predictions and the
//! fitted optimum, on fixtures written by `scripts/sklearn_fixtures.py`.

use pvi::gp::likelihood::LmlEvaluator;
use pvi::gp::{fit, FitOptions, Gp, GpHyperparameters, GpWorkspace, HyperBounds};
use serde_json::Value;

const SETS: [&str; 3] = ["robot6", "mc2", "small3"];

fn fixture(name: &str) -> Value {
    let path = format!(
        "{}/tests/fixtures/gp_{name}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn rows(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().flat_map(floats).collect()
}

fn hyper(e: &Value) -> GpHyperparameters {
    GpHyperparameters {
        lengthscales: floats(&e["lengthscales"]),
        signal_std: e["signal_std"].as_f64().unwrap(),
        noise_std: e["noise_std"].as_f64().unwrap(),
    }
}

fn close(a: f64, b: f64, rel: f64, abs: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()) + abs
}

#[test]
fn log_marginal_likelihood_and_gradient_match_sklearn() {
    for name in SETS {
        let f = fixture(name);
        let dim = f["input_dim"].as_u64().unwrap() as usize;
        let (x, y) = (rows(&f["X"]), floats(&f["y"]));
        let evaluator = LmlEvaluator::new(&x, dim, &y).unwrap();
        for e in f["evaluations"].as_array().unwrap() {
            let h = hyper(e);
            let mut grad = vec![0.0; dim + 2];
            let lml = evaluator.eval(&h.to_log_params(), Some(&mut grad)).unwrap();
            let expected = e["log_marginal_likelihood"].as_f64().unwrap();
            assert!(
                close(lml, expected, 1e-8, 1e-8),
                "{name} {}: {lml} vs {expected}",
                e["label"]
            );
            let expected_grad = floats(&e["gradient"]);
            let scale = expected_grad.iter().fold(1.0f64, |m, g| m.max(g.abs()));
            for (k, (g, eg)) in grad.iter().zip(&expected_grad).enumerate() {
                assert!(
                    (g - eg).abs() <= 1e-7 * scale,
                    "{name} {} grad[{k}]: {g} vs {eg}",
                    e["label"]
                );
            }
        }
    }
}

#[test]
fn predictions_match_sklearn() {
    for name in SETS {
        let f = fixture(name);
        let dim = f["input_dim"].as_u64().unwrap() as usize;
        let (x, y) = (rows(&f["X"]), floats(&f["y"]));
        for e in f["evaluations"].as_array().unwrap() {
            let h = hyper(e);
            let signal_var = h.signal_std * h.signal_std;
            let gp = Gp::new(&x, dim, &y, h).unwrap();
            let mut ws = GpWorkspace::new(gp.len(), dim);
            let test_x = rows(&e["test_X"]);
            let y_scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for (i, (m, v)) in floats(&e["pred_mean"])
                .iter()
                .zip(floats(&e["pred_latent_var"]))
                .enumerate()
            {
                let (mean, var) = gp.predict(&test_x[i * dim..(i + 1) * dim], &mut ws);
                assert!(
                    close(mean, *m, 1e-6, 1e-9 * y_scale),
                    "{name} {} mean {i}: {mean} vs {m}",
                    e["label"]
                );
                assert!(
                    close(var, v, 1e-5, 1e-9 * signal_var),
                    "{name} {} var {i}: {var} vs {v}",
                    e["label"]
                );
            }
        }
    }
}

#[test]
fn fit_reaches_at_least_the_sklearn_optimum() {
    for name in SETS {
        let f = fixture(name);
        let dim = f["input_dim"].as_u64().unwrap() as usize;
        let (x, y) = (rows(&f["X"]), floats(&f["y"]));
        let b: Vec<[f64; 2]> = f["bounds"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                let r = floats(r);
                [r[0], r[1]]
            })
            .collect();
        let options = FitOptions {
            bounds: HyperBounds {
                lengthscales: b[..dim].to_vec(),
                signal_std: b[dim],
                noise_std: b[dim + 1],
            },
            restarts: 4,
            max_iterations: 300,
            seed: 1,
        };
        let gp = fit(&x, dim, &y, &options).unwrap();
        let ours = gp.log_marginal_likelihood();
        let theirs = f["sklearn_optimum"]["log_marginal_likelihood"]
            .as_f64()
            .unwrap();
        assert!(
            ours >= theirs - 1e-6 * theirs.abs().max(1.0),
            "{name}: ours {ours} < sklearn {theirs}"
        );
        eprintln!("{name}: LML ours {ours:.6} sklearn {theirs:.6}");
    }
}

#[test]
fn input_gradients_match_finite_differences() {
    for name in SETS {
        let f = fixture(name);
        let dim = f["input_dim"].as_u64().unwrap() as usize;
        let (x, y) = (rows(&f["X"]), floats(&f["y"]));
        let e = &f["evaluations"][0];
        let gp = Gp::new(&x, dim, &y, hyper(e)).unwrap();
        let mut ws = GpWorkspace::new(gp.len(), dim);
        let test_x = rows(&e["test_X"]);
        for p in test_x.chunks(dim).take(6) {
            // Gradient over every input, then over a trailing block only.
            for first in [0, dim / 2] {
                let g = dim - first;
                let (mut dm, mut dv) = (vec![0.0; g], vec![0.0; g]);
                let (m0, v0) = gp.predict_with_gradient(p, first, &mut ws, &mut dm, &mut dv);
                let (m1, v1) = gp.predict(p, &mut ws);
                assert!(close(m0, m1, 1e-12, 1e-300) && close(v0, v1, 1e-9, 1e-300));
                for c in 0..g {
                    let d = first + c;
                    let h = 1e-5 * e["lengthscales"][d].as_f64().unwrap();
                    let (mut xp, mut xm) = (p.to_vec(), p.to_vec());
                    xp[d] += h;
                    xm[d] -= h;
                    let (mp, vp) = gp.predict(&xp, &mut ws);
                    let (mm, vm) = gp.predict(&xm, &mut ws);
                    let (fd_m, fd_v) = ((mp - mm) / (2.0 * h), (vp - vm) / (2.0 * h));
                    let sm = (dm[c].abs() + fd_m.abs()) * 1e-5 + 1e-9 * (m0.abs() + 1.0) / h * 1e-6;
                    let sv = (dv[c].abs() + fd_v.abs()) * 1e-5 + 1e-12 * v0.abs().max(1e-12) / h;
                    assert!(
                        (dm[c] - fd_m).abs() <= sm,
                        "{name} dmean/dx{d}: {} vs {fd_m}",
                        dm[c]
                    );
                    assert!(
                        (dv[c] - fd_v).abs()
                            <= sv.max(1e-10 * e["signal_std"].as_f64().unwrap().powi(2) / h),
                        "{name} dvar/dx{d}: {} vs {fd_v}",
                        dv[c]
                    );
                }
            }
        }
    }
}

#[test]
fn bad_inputs_are_refused() {
    let x = [0.0, 1.0, 2.0];
    let y = [0.0, 1.0, f64::NAN];
    let h = GpHyperparameters {
        lengthscales: vec![1.0],
        signal_std: 1.0,
        noise_std: 0.1,
    };
    assert!(Gp::new(&x, 1, &y, h.clone()).is_err());
    assert!(Gp::new(&x, 1, &[0.0, 1.0], h.clone()).is_err());
    assert!(Gp::new(&x, 2, &[0.0], h.clone()).is_err());
    let bad = GpHyperparameters {
        lengthscales: vec![-1.0],
        ..h
    };
    assert!(Gp::new(&x, 1, &[0.0, 1.0, 2.0], bad).is_err());
}
