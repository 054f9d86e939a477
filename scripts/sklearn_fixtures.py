#!/usr/bin/env python3
"""Generate scikit-learn oracle fixtures for the `pvi` Gaussian-process tests.

What it produces (all under ``tests/fixtures/``, relative to the repository root):

* ``gp_robot6.json``, ``gp_mc2.json``, ``gp_small3.json`` -- one file per synthetic
  data set: the training data, several hyperparameter evaluations (log marginal
  likelihood, its gradient in OUR parametrisation, and latent predictions at 10
  test inputs), and scikit-learn's fitted optimum (L-BFGS-B, 10 restarts,
  ``random_state=0``) together with the bounds that were used.
* ``transitions_small.csv`` -- 25 mountain-car-continuous transitions in the
  project's CSV format (header ``s0,s1,a0,n0,n1``).
* ``transitions_small_sklearn.json`` -- scikit-learn's fitted optimum for each
  state dimension j of that CSV (inputs ``[s0, s1, a0]``, target ``n_j - s_j``).

Model (SPEC section 2): ``ConstantKernel(sf^2) * RBF(ell_1..ell_D) + WhiteKernel(sn^2)``
in ``GaussianProcessRegressor(alpha=0.0, normalize_y=False)``.
Our parameter vector is ``theta = (log ell_1..log ell_D, log sf, log sn)`` (standard
deviations, natural log); sklearn's ``kernel.theta`` is ``(log sf^2, log ell_1..ell_D,
log sn^2)``, so dL/dlog sf = 2 dL/dlog sf^2 and dL/dlog sn = 2 dL/dlog sn^2.
Every fixture is self-checked here: the gradient against a central finite
difference, sklearn's LML/gradient/predictions against an independent NumPy
implementation, and the latent-variance construction against the WhiteKernel one.

Everything is deterministic (fixed seeds).  Run from the repository root:

    pip install -r scripts/requirements.txt
    python3 scripts/sklearn_fixtures.py
"""

import csv
import json
import math
import os
import warnings

import numpy as np
import scipy
import sklearn
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "tests", "fixtures")

ALPHA = 0.0  # GaussianProcessRegressor(alpha=...) for the WhiteKernel model; sklearn accepts 0.
N_RESTARTS = 10
RANDOM_STATE = 0
# Bounds, in OUR parametrisation (std deviations / lengthscales):
LS_LO, LS_HI = 1e-3, 1e3  # lengthscale_d in [LS_LO * range_d, LS_HI * range_d]
SF_LO, SF_HI = 1e-3, 1e3  # signal_std in [SF_LO * std(y), SF_HI * std(y)]
SN_LO, SN_HI = 1e-6, 1e1  # noise_std in [SN_LO * std(y), SN_HI * std(y)]  (noise floor)
# The transitions are noise-free simulator output, so the likelihood drives noise_std to its
# floor; at 1e-6 * std(y) K_y has a condition number ~1e13 and the optimum's LML is not
# reproducible (sklearn and the NumPy reference differ by 7e-3).  That fixture uses a higher floor.
SN_LO_TRANSITIONS = 1e-3
# std() everywhere is the population std (NumPy default, ddof = 0).


def ffloat(a):
    """numpy -> plain Python floats (json writes them with repr, i.e. round-trip exact)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0:
        return float(a)
    return [ffloat(r) for r in a]


# ----------------------------------------------------------------------------------------
# Parametrisation helpers
# ----------------------------------------------------------------------------------------

def make_kernel(ls, sf, sn, bounds):
    """sklearn kernel at (ls, sf, sn) with `bounds` given in our parametrisation."""
    D = len(ls)
    b = np.asarray(bounds)
    return ConstantKernel(sf**2, (b[D, 0] ** 2, b[D, 1] ** 2)) * RBF(
        np.asarray(ls, dtype=np.float64), [tuple(b[d]) for d in range(D)]
    ) + WhiteKernel(sn**2, (b[D + 1, 0] ** 2, b[D + 1, 1] ** 2))


def check_order(kernel, D):
    names = []
    for h in kernel.hyperparameters:
        names += [h.name] * h.n_elements
    expected = ["k1__k1__constant_value"] + ["k1__k2__length_scale"] * D + ["k2__noise_level"]
    assert names == expected, names


def ours_to_sk(theta):
    """(log ell..., log sf, log sn) -> sklearn (log sf^2, log ell..., log sn^2)."""
    theta = np.asarray(theta, dtype=np.float64)
    return np.concatenate([[2.0 * theta[-2]], theta[:-2], [2.0 * theta[-1]]])


def sk_to_ours(theta_sk):
    theta_sk = np.asarray(theta_sk, dtype=np.float64)
    return np.concatenate([theta_sk[1:-1], [0.5 * theta_sk[0]], [0.5 * theta_sk[-1]]])


def sk_grad_to_ours(g_sk):
    """dL/d(sklearn theta) -> dL/d(our theta): ell unchanged, sf and sn doubled."""
    g_sk = np.asarray(g_sk, dtype=np.float64)
    return np.concatenate([g_sk[1:-1], [2.0 * g_sk[0]], [2.0 * g_sk[-1]]])


def unpack(theta):
    theta = np.asarray(theta, dtype=np.float64)
    return np.exp(theta[:-2]), math.exp(theta[-2]), math.exp(theta[-1])


# ----------------------------------------------------------------------------------------
# Independent NumPy reference (SPEC section 2 formulas), used only as a cross-check
# ----------------------------------------------------------------------------------------

def se(A, B, ls, sf):
    d = (A[:, None, :] - B[None, :, :]) / ls
    return sf**2 * np.exp(-0.5 * np.sum(d * d, axis=-1))


def np_lml_grad(X, y, theta):
    ls, sf, sn = unpack(theta)
    n, D = X.shape
    K = se(X, X, ls, sf)
    Ky = K + sn**2 * np.eye(n)
    L = np.linalg.cholesky(Ky)
    a = np.linalg.solve(L.T, np.linalg.solve(L, y))
    lml = -0.5 * y @ a - np.sum(np.log(np.diag(L))) - 0.5 * n * math.log(2 * math.pi)
    Kinv = np.linalg.solve(L.T, np.linalg.solve(L, np.eye(n)))
    W = np.outer(a, a) - Kinv
    g = np.empty(D + 2)
    for d in range(D):
        diff = (X[:, None, d] - X[None, :, d]) ** 2 / ls[d] ** 2
        g[d] = 0.5 * np.sum(W * (K * diff))
    g[D] = 0.5 * np.sum(W * (2.0 * K))
    g[D + 1] = 0.5 * np.trace(W) * 2.0 * sn**2
    return lml, g


def np_predict(X, y, theta, Xs):
    ls, sf, sn = unpack(theta)
    n = X.shape[0]
    L = np.linalg.cholesky(se(X, X, ls, sf) + sn**2 * np.eye(n))
    a = np.linalg.solve(L.T, np.linalg.solve(L, y))
    Ks = se(Xs, X, ls, sf)
    V = np.linalg.solve(L, Ks.T)
    return Ks @ a, sf**2 - np.sum(V * V, axis=0)


# ----------------------------------------------------------------------------------------
# Fixture pieces
# ----------------------------------------------------------------------------------------

def data_bounds(X, y, sn_lo=SN_LO):
    rng_ = X.max(axis=0) - X.min(axis=0)
    sy = float(np.std(y))
    b = [[LS_LO * r, LS_HI * r] for r in rng_]
    b.append([SF_LO * sy, SF_HI * sy])
    b.append([sn_lo * sy, SN_HI * sy])
    return b


def initial_guess(X, y):
    return np.std(X, axis=0), float(np.std(y)), float(np.std(y)) / 10.0


def evaluate(X, y, ls, sf, sn, bounds, test_X):
    D = X.shape[1]
    ls = np.asarray(ls, dtype=np.float64)
    bnd = np.asarray(bounds)
    assert np.all(ls > bnd[:D, 0]) and np.all(ls < bnd[:D, 1])
    assert bnd[D, 0] < sf < bnd[D, 1] and bnd[D + 1, 0] < sn < bnd[D + 1, 1]

    kernel = make_kernel(ls, sf, sn, bounds)
    check_order(kernel, D)
    gpr = GaussianProcessRegressor(kernel, alpha=ALPHA, optimizer=None, normalize_y=False)
    gpr.fit(X, y)
    theta_ours = np.concatenate([np.log(ls), [math.log(sf), math.log(sn)]])
    theta_sk = ours_to_sk(theta_ours)
    assert np.allclose(gpr.kernel_.theta, theta_sk, rtol=0, atol=1e-12)

    lml, g_sk = gpr.log_marginal_likelihood(theta_sk, eval_gradient=True)
    grad = sk_grad_to_ours(g_sk)
    assert abs(lml - gpr.log_marginal_likelihood_value_) <= 1e-9 * (1 + abs(lml))

    # Central finite difference in OUR parametrisation.
    h = 1e-5
    fd = np.empty_like(grad)
    for i in range(len(theta_ours)):
        tp, tm = theta_ours.copy(), theta_ours.copy()
        tp[i] += h
        tm[i] -= h
        fd[i] = (gpr.log_marginal_likelihood(ours_to_sk(tp))
                 - gpr.log_marginal_likelihood(ours_to_sk(tm))) / (2 * h)
    tol = 1e-5 * np.maximum(1.0, np.abs(grad)) + 1e-7 * (1.0 + abs(lml))
    assert np.all(np.abs(fd - grad) <= tol), (fd, grad)

    # Independent NumPy check of LML and gradient.
    lml_np, g_np = np_lml_grad(X, y, theta_ours)
    assert abs(lml_np - lml) <= 1e-8 * (1 + abs(lml)), (lml_np, lml)
    assert np.all(np.abs(g_np - grad) <= 1e-7 * (1 + np.abs(grad)) + 1e-8 * (1 + abs(lml))), (g_np, grad)

    # Predictions: WhiteKernel model includes sn^2 at test points; latent model does not.
    mean_w, std_w = gpr.predict(test_X, return_std=True)
    latent = GaussianProcessRegressor(
        ConstantKernel(sf**2, "fixed") * RBF(ls, "fixed"),
        alpha=sn**2, optimizer=None, normalize_y=False,
    ).fit(X, y)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a clipped negative variance would warn: fail instead
        mean_l, std_l = latent.predict(test_X, return_std=True)
    var_w, var_l = std_w**2, std_l**2
    scale_y = max(float(np.max(np.abs(y))), 1e-300)
    assert np.allclose(mean_w, mean_l, rtol=1e-9, atol=1e-12 * scale_y)
    assert np.allclose(var_w - var_l, sn**2, rtol=0, atol=1e-9 * sf**2 + 1e-6 * sn**2)
    m_np, v_np = np_predict(X, y, theta_ours, test_X)
    assert np.allclose(m_np, mean_l, rtol=1e-7, atol=1e-10 * scale_y)
    assert np.allclose(v_np, var_l, rtol=1e-6, atol=1e-10 * sf**2)
    assert np.all(var_l >= 0) and np.all(var_l <= sf**2 * (1 + 1e-12))

    return {
        "lengthscales": ffloat(ls),
        "signal_std": float(sf),
        "noise_std": float(sn),
        "log_marginal_likelihood": float(lml),
        "gradient": ffloat(grad),
        "test_X": ffloat(test_X),
        "pred_mean": ffloat(mean_l),
        "pred_latent_var": ffloat(var_l),
    }


def fit_optimum(X, y, bounds):
    D = X.shape[1]
    ls0, sf0, sn0 = initial_guess(X, y)
    kernel = make_kernel(ls0, sf0, sn0, bounds)
    check_order(kernel, D)
    gpr = GaussianProcessRegressor(
        kernel, alpha=ALPHA, normalize_y=False,
        n_restarts_optimizer=N_RESTARTS, random_state=RANDOM_STATE,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gpr.fit(X, y)
    theta = sk_to_ours(gpr.kernel_.theta)
    ls, sf, sn = unpack(theta)
    lml = float(gpr.log_marginal_likelihood_value_)
    lml_np, g_np = np_lml_grad(X, y, theta)
    assert abs(lml_np - lml) <= 1e-8 * (1 + abs(lml)), (lml_np, lml)
    lb = np.log(np.asarray(bounds))
    at_bound = [bool(theta[i] - lb[i, 0] < 1e-6 or lb[i, 1] - theta[i] < 1e-6)
                for i in range(D + 2)]
    lml0 = float(gpr.log_marginal_likelihood(ours_to_sk(np.concatenate(
        [np.log(ls0), [math.log(sf0), math.log(sn0)]]))))
    assert lml >= lml0 - 1e-9, "optimum worse than the initial guess"
    return {
        "lengthscales": ffloat(ls),
        "signal_std": float(sf),
        "noise_std": float(sn),
        "log_marginal_likelihood": lml,
        "gradient": ffloat(g_np),
        "at_bound": at_bound,
        "initial_guess": {"lengthscales": ffloat(ls0), "signal_std": sf0, "noise_std": sn0,
                          "log_marginal_likelihood": lml0},
        "sklearn_warnings": sorted({f"{w.category.__name__}: {str(w.message).splitlines()[0]}"
                                    for w in caught}),
    }


def make_test_X(rng, X, n_in=6, n_out=4):
    lo, hi = X.min(axis=0), X.max(axis=0)
    r = hi - lo
    D = X.shape[1]
    inside = lo + r * rng.uniform(0.05, 0.95, size=(n_in, D))
    out = lo + r * rng.uniform(0.0, 1.0, size=(n_out, D))
    # each outside point leaves the box in at least one coordinate, by 10%..60% of the range;
    # the last one is outside in every coordinate.
    for k in range(n_out):
        dims = rng.permutation(D)[: 1 + k % D] if k < n_out - 1 else np.arange(D)
        for d in dims:
            side = rng.choice([-1.0, 1.0])
            dist = r[d] * rng.uniform(0.1, 0.6)
            out[k, d] = (hi[d] + dist) if side > 0 else (lo[d] - dist)
    return np.vstack([inside, out])


def eval_settings(X, y):
    """Hyperparameter settings for the evaluations: SPEC initial guess + deliberately off ones."""
    D = X.shape[1]
    ls0, sf0, sn0 = initial_guess(X, y)
    rng_ = X.max(axis=0) - X.min(axis=0)
    alt = np.array([3.0 if d % 2 == 0 else 0.5 for d in range(D)])
    mix = np.array([0.15, 2.0, 0.7, 5.0, 0.3, 1.2][:D] if D <= 6 else np.ones(D))
    return [
        ("initial_guess", ls0, sf0, sn0),
        ("short_ls_loud", 0.3 * ls0, 2.0 * sf0, 0.3 * sf0),
        ("alternating_ls_quiet", alt * ls0, 0.5 * sf0, 0.02 * sf0),
        ("range_mixed", mix * rng_, 1.3 * sf0, 0.05 * sf0),
    ]


def gp_fixture(name, X, y, seed, description):
    rng = np.random.default_rng(seed + 1000)
    bounds = data_bounds(X, y)
    test_X = make_test_X(rng, X)
    evals = []
    for label, ls, sf, sn in eval_settings(X, y):
        e = evaluate(X, y, ls, sf, sn, bounds, test_X)
        evals.append({"label": label, **e})
    opt = fit_optimum(X, y, bounds)
    D = X.shape[1]
    fixture = {
        "name": name,
        "description": description,
        "input_dim": D,
        "n": int(X.shape[0]),
        "X": ffloat(X),
        "y": ffloat(y),
        "theta_order": "[log lengthscale_1..D, log signal_std, log noise_std]",
        "bounds": ffloat(bounds),
        "evaluations": evals,
        "sklearn_optimum": opt,
        "meta": meta(),
    }
    return fixture


def meta(sn_lo=SN_LO):
    return {
        "generator": "scripts/sklearn_fixtures.py",
        "sklearn_version": sklearn.__version__,
        "numpy_version": np.__version__,
        "scipy_version": scipy.__version__,
        "kernel": "ConstantKernel(signal_std^2) * RBF(lengthscales) + WhiteKernel(noise_std^2)",
        "gpr": {"alpha": ALPHA, "normalize_y": False, "optimizer": "fmin_l_bfgs_b",
                "n_restarts_optimizer": N_RESTARTS, "random_state": RANDOM_STATE},
        "bounds_rule": {
            "lengthscale": f"[{LS_LO:g}, {LS_HI:g}] * (max - min) of the column",
            "signal_std": f"[{SF_LO:g}, {SF_HI:g}] * std(y)",
            "noise_std": f"[{sn_lo:g}, {SN_HI:g}] * std(y)",
            "std": "population std (ddof = 0)",
        },
        "initial_guess_rule": "lengthscales = std(X) per column, signal_std = std(y), noise_std = std(y)/10",
        "pred_latent_var": "signal_std^2 - k*^T K_y^-1 k* (no noise term)",
    }


# ----------------------------------------------------------------------------------------
# Data sets
# ----------------------------------------------------------------------------------------

def data_robot6(seed=6):
    rng = np.random.default_rng(seed)
    n = 30
    pose = rng.uniform(-0.2, 1.2, size=(n, 3))
    wheels = rng.uniform(-3000.0, 3000.0, size=(n, 3))
    X = np.hstack([pose, wheels])
    comb = 0.5 * wheels[:, 0] - wheels[:, 1] + 0.5 * wheels[:, 2]
    y = (0.01 * np.tanh(comb / 3000.0)
         + 0.002 * np.sin(2.0 * pose[:, 2]) * pose[:, 0]
         + rng.normal(0.0, 0.002, size=n))
    desc = ("robot-like: columns 0-2 pose in [-0.2, 1.2], columns 3-5 wheel speeds in [-3000, 3000]; "
            "y = 0.01 tanh((0.5 w0 - w1 + 0.5 w2)/3000) + 0.002 sin(2 p2) p0 + N(0, 0.002^2)")
    return X, y, seed, desc


def data_mc2(seed=2):
    rng = np.random.default_rng(seed)
    n = 500
    x = rng.uniform(-1.2, 0.6, size=n)
    v = rng.uniform(-0.07, 0.07, size=n)
    X = np.column_stack([x, v])
    y = -0.0025 * np.cos(3.0 * x) + 0.001 * v * np.sin(x) + rng.normal(0.0, 1e-4, size=n)
    desc = ("mountain-car-like: x in [-1.2, 0.6], v in [-0.07, 0.07]; "
            "y = -0.0025 cos(3x) + 0.001 v sin(x) + N(0, 1e-4^2)")
    return X, y, seed, desc


def data_small3(seed=3):
    rng = np.random.default_rng(seed)
    n = 20
    X = rng.uniform(-1.0, 1.0, size=(n, 3))
    y = np.sin(2.0 * X[:, 0]) + X[:, 1] * X[:, 2] + rng.normal(0.0, 0.05, size=n)
    desc = "X in [-1, 1]^3; y = sin(2 x0) + x1 x2 + N(0, 0.05^2)"
    return X, y, seed, desc


def mountain_car_step(x, v, a):
    """Gymnasium MountainCarContinuous-v0 dynamics (SPEC section 7), one step."""
    force = min(max(a, -1.0), 1.0)
    v = v + force * 0.0015 - 0.0025 * math.cos(3.0 * x)
    v = min(max(v, -0.07), 0.07)
    x = x + v
    x = min(max(x, -1.2), 0.6)
    if x == -1.2 and v < 0:
        v = 0.0
    return x, v


def transitions_small(seed=25):
    """25 noise-free transitions: 5 episodes x 5 steps, actions uniform in [-1, 1].

    Episode 0 starts at the task start (x ~ U[-0.6, -0.4], v = 0); episodes 1-4 start from
    random states of the box (x ~ U[-1.2, 0.5], v ~ U[-0.07, 0.07]) so the 25 rows are not
    all on the valley floor."""
    rng = np.random.default_rng(seed)
    rows = []
    for ep in range(5):
        if ep == 0:
            x, v = rng.uniform(-0.6, -0.4), 0.0
        else:
            x, v = rng.uniform(-1.2, 0.5), rng.uniform(-0.07, 0.07)
        for _ in range(5):
            a = rng.uniform(-1.0, 1.0)
            nx, nv = mountain_car_step(x, v, a)
            rows.append((x, v, a, nx, nv))
            x, v = nx, nv
    return np.array(rows)


# ----------------------------------------------------------------------------------------

def write_json(path, obj):
    with open(path, "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")


def summary_line(name, fx):
    o = fx["sklearn_optimum"]
    return (f"{name:10s} n={fx['n']:3d} D={fx['input_dim']}  opt LML={o['log_marginal_likelihood']:.6f}  "
            f"ls={np.array2string(np.array(o['lengthscales']), precision=4)}  "
            f"sf={o['signal_std']:.4g} sn={o['noise_std']:.4g}  at_bound={o['at_bound']}")


def main():
    os.makedirs(OUT, exist_ok=True)
    print(f"sklearn {sklearn.__version__}, numpy {np.__version__}, scipy {scipy.__version__}")

    for name, gen in [("robot6", data_robot6), ("mc2", data_mc2), ("small3", data_small3)]:
        X, y, seed, desc = gen()
        fx = gp_fixture(name, X, y, seed, desc)
        write_json(os.path.join(OUT, f"gp_{name}.json"), fx)
        print(summary_line(name, fx))
        for e in fx["evaluations"]:
            print(f"    eval {e['label']:22s} LML={e['log_marginal_likelihood']:14.6f} "
                  f"|grad|={np.linalg.norm(e['gradient']):.4g}  "
                  f"var/sf2 in [{min(e['pred_latent_var']) / e['signal_std']**2:.3g}, "
                  f"{max(e['pred_latent_var']) / e['signal_std']**2:.3g}]")
        if fx["sklearn_optimum"]["sklearn_warnings"]:
            print("    warnings:", fx["sklearn_optimum"]["sklearn_warnings"])

    T = transitions_small()
    csv_path = os.path.join(OUT, "transitions_small.csv")
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["s0", "s1", "a0", "n0", "n1"])
        for r in T:
            w.writerow([repr(float(v)) for v in r])
    # Re-read the CSV so the fit uses exactly the values a CSV reader gets.
    with open(csv_path) as f:
        rd = csv.reader(f)
        header = next(rd)
        T2 = np.array([[float(v) for v in row] for row in rd])
    assert header == ["s0", "s1", "a0", "n0", "n1"] and T2.shape == (25, 5)
    assert np.array_equal(T, T2)
    X = T2[:, :3]
    dims = []
    for j in range(2):
        y = T2[:, 3 + j] - T2[:, j]
        bounds = data_bounds(X, y, SN_LO_TRANSITIONS)
        opt = fit_optimum(X, y, bounds)
        dims.append({"dim": j, "target": f"n{j} - s{j}", "bounds": ffloat(bounds), **opt})
        print(f"transitions dim {j}: opt LML={opt['log_marginal_likelihood']:.6f} "
              f"ls={np.array2string(np.array(opt['lengthscales']), precision=4)} "
              f"sf={opt['signal_std']:.4g} sn={opt['noise_std']:.4g} at_bound={opt['at_bound']}")
        if opt["sklearn_warnings"]:
            print("    warnings:", opt["sklearn_warnings"])
    write_json(os.path.join(OUT, "transitions_small_sklearn.json"), {
        "csv": "transitions_small.csv",
        "inputs": ["s0", "s1", "a0"],
        "theta_order": "[log lengthscale_1..D, log signal_std, log noise_std]",
        "dims": dims,
        "meta": meta(SN_LO_TRANSITIONS),
    })
    print(f"wrote fixtures to {OUT}")


if __name__ == "__main__":
    main()
