#!/usr/bin/env python3
"""GP hyperparameter fits: pvi against scikit-learn, same data, bounds, starts, in one run.

Install (once, the versions pinned for the fixtures too):

    pip install -r scripts/requirements.txt

Run from the repository root:

    python3 scripts/gp_fit_compare.py                 # n = 100, 200, 400, 800 (2 inputs) and 50, 100, 200 (6 inputs)
    python3 scripts/gp_fit_compare.py --rounds 1 --sizes mc2:200,400

What it does, per data set (synthetic, fixed seeds):

* the model of both sides is ``ConstantKernel(sf^2) * RBF(ell_1..ell_D) + WhiteKernel(sn^2)``
  in ``GaussianProcessRegressor(alpha=0, normalize_y=False)``, optimiser ``fmin_l_bfgs_b``
  (scipy's L-BFGS-B, sklearn's defaults), ``n_restarts_optimizer = R`` and
  ``random_state = 0``;
* the bounds are pvi's defaults (``RelativeBounds::default()``: ell_d in [0.05, 1e4] std(X_d),
  sf in [1e-3, 1e3] std(y), sn in [max(1e-4 std(y), 1e-8), max(std(y), 1e-7)]) and the first
  start is pvi's initial guess (ell = std(X), sf = std(y), sn = std(y)/10);
* pvi gets exactly sklearn's starts (the initial guess, then the R draws of sklearn's
  ``RandomState(0)`` in its bounds), converted to its log-std parametrisation, through
  ``cargo bench --bench gp_fit -- --job FILE`` (built once, before the timing);
* the two sides alternate, ``--rounds`` times (sklearn first in odd rounds, pvi first in
  even ones); each side's wall time is that of the fit alone (``gpr.fit`` in this process,
  ``fit_from`` inside the Rust process), so process start-up is not counted;
* evaluations are those of all starts: sklearn's (counted by a subclass that only increments
  a counter) each compute the likelihood and its gradient; pvi's are counted twice, as
  likelihood values (one Cholesky factorisation each, line-search trials included) and as
  gradients (each from the factor of a value at the same point);
* LML equality is checked three ways: the best LML of each side, and sklearn's own
  ``log_marginal_likelihood`` at pvi's optimum (an independent evaluation of pvi's answer).

The table (markdown) goes to stdout; ``--json FILE`` writes every measurement.
Threads: sklearn's BLAS uses its default (all cores; ``--sklearn-threads N`` limits it), pvi its
default rayon pool (all cores; ``RAYON_NUM_THREADS`` sets it); both are printed.
"""

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
import scipy
import sklearn
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESTARTS = 4
MAX_ITERATIONS = 200


def spread(v):
    """pvi's `spread`: population std, or 1 for (near-)constant data."""
    v = np.asarray(v, dtype=np.float64)
    sd = float(np.std(v))
    mean = float(np.mean(v))
    return sd if (np.isfinite(sd) and sd > 1e-12 * max(abs(mean), 1e-300) and sd > 0) else 1.0


def pvi_bounds(X, y):
    """`RelativeBounds::default().resolve(X, D, y)` in pvi: rows [lo, hi], ells then sf, sn."""
    sy = spread(y)
    b = [[0.05 * spread(X[:, d]), 1e4 * spread(X[:, d])] for d in range(X.shape[1])]
    b.append([1e-3 * sy, 1e3 * sy])
    b.append([max(1e-4 * sy, 1e-8), max(1.0 * sy, 1e-7)])
    return b


def initial_guess(X, y):
    sy = spread(y)
    return np.array([spread(X[:, d]) for d in range(X.shape[1])]), sy, sy / 10.0


def make_kernel(ls, sf, sn, bounds):
    D = len(ls)
    b = np.asarray(bounds)
    return ConstantKernel(sf**2, (b[D, 0] ** 2, b[D, 1] ** 2)) * RBF(
        np.asarray(ls, dtype=np.float64), [tuple(b[d]) for d in range(D)]
    ) + WhiteKernel(sn**2, (b[D + 1, 0] ** 2, b[D + 1, 1] ** 2))


def sk_to_ours(theta_sk):
    t = np.asarray(theta_sk, dtype=np.float64)
    return np.concatenate([t[1:-1], [0.5 * t[0]], [0.5 * t[-1]]])


def ours_to_sk(theta):
    t = np.asarray(theta, dtype=np.float64)
    return np.concatenate([[2.0 * t[-2]], t[:-2], [2.0 * t[-1]]])


class CountingGPR(GaussianProcessRegressor):
    """sklearn's regressor, counting likelihood evaluations and recording each start."""

    def fit(self, X, y):
        self.evaluations_ = 0
        self.starts_ = []
        return super().fit(X, y)

    def log_marginal_likelihood(self, *args, **kwargs):
        self.evaluations_ += 1
        return super().log_marginal_likelihood(*args, **kwargs)

    def _constrained_optimization(self, obj_func, initial_theta, bounds):
        before = self.evaluations_
        theta, fmin = super()._constrained_optimization(obj_func, initial_theta, bounds)
        self.starts_.append({"start": np.array(initial_theta), "evaluations": self.evaluations_ - before,
                             "lml": -float(fmin)})
        return theta, fmin


# ----------------------------------------------------------------------------------------
# Data sets (as the fixtures' generators, at any n)
# ----------------------------------------------------------------------------------------

def data_mc2(n, seed=2):
    rng = np.random.default_rng(seed + n)
    x = rng.uniform(-1.2, 0.6, size=n)
    v = rng.uniform(-0.07, 0.07, size=n)
    X = np.column_stack([x, v])
    y = -0.0025 * np.cos(3.0 * x) + 0.001 * v * np.sin(x) + rng.normal(0.0, 1e-4, size=n)
    return X, y


def data_robot6(n, seed=6):
    rng = np.random.default_rng(seed + n)
    pose = rng.uniform(-0.2, 1.2, size=(n, 3))
    wheels = rng.uniform(-3000.0, 3000.0, size=(n, 3))
    X = np.hstack([pose, wheels])
    comb = 0.5 * wheels[:, 0] - wheels[:, 1] + 0.5 * wheels[:, 2]
    y = (0.01 * np.tanh(comb / 3000.0) + 0.002 * np.sin(2.0 * pose[:, 2]) * pose[:, 0]
         + rng.normal(0.0, 0.002, size=n))
    return X, y


DATA = {"mc2": data_mc2, "robot6": data_robot6}
DEFAULT_SIZES = "mc2:100,200,400,800;robot6:50,100,200"


# ----------------------------------------------------------------------------------------

def pvi_binary():
    """Builds the gp_fit bench once and returns its executable."""
    out = subprocess.run(
        ["cargo", "bench", "--bench", "gp_fit", "--no-run", "--message-format=json"],
        cwd=ROOT, check=True, stdout=subprocess.PIPE, text=True)
    exe = None
    for line in out.stdout.splitlines():
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            continue
        if msg.get("reason") == "compiler-artifact" and msg.get("target", {}).get("name") == "gp_fit" \
                and msg.get("executable"):
            exe = msg["executable"]
    if exe is None:
        sys.exit("could not find the gp_fit bench executable")
    return exe


def sklearn_starts(kernel, restarts, random_state=0):
    """The starts sklearn's fit will use: the kernel's theta, then `restarts` uniform draws."""
    rng = np.random.RandomState(random_state)
    bounds = kernel.bounds
    return [kernel.theta.copy()] + [rng.uniform(bounds[:, 0], bounds[:, 1]) for _ in range(restarts)]


def run_sklearn(X, y, bounds):
    ls0, sf0, sn0 = initial_guess(X, y)
    gpr = CountingGPR(make_kernel(ls0, sf0, sn0, bounds), alpha=0.0, normalize_y=False,
                      n_restarts_optimizer=RESTARTS, random_state=0)
    t = time.perf_counter()
    gpr.fit(X, y)
    seconds = time.perf_counter() - t
    return seconds, gpr


def run_pvi(exe, job_path):
    out = subprocess.run([exe, "--job", job_path], check=True, stdout=subprocess.PIPE, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternations of the two sides per data set")
    ap.add_argument("--sizes", default=DEFAULT_SIZES,
                    help="data sets and sizes, e.g. 'mc2:200,400;robot6:100' (default: %(default)s)")
    ap.add_argument("--json", help="write every measurement to this file")
    ap.add_argument("--sklearn-threads", type=int,
                    help="limit sklearn's BLAS to this many threads (default: its own default, all cores)")
    args = ap.parse_args()
    if args.sklearn_threads:
        from threadpoolctl import threadpool_limits
        threadpool_limits(args.sklearn_threads)

    exe = pvi_binary()
    try:
        from threadpoolctl import threadpool_info
        blas = "; ".join(f"{i.get('internal_api')} {i.get('version')} {i.get('num_threads')} threads"
                         for i in threadpool_info())
    except Exception:  # noqa: BLE001 - informational only
        blas = "unknown"
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"# sklearn {sklearn.__version__}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"python {platform.python_version()}; BLAS: {blas}")
    print(f"# machine: {cpu}, {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at start")

    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for part in args.sizes.split(";"):
            name, sizes = part.split(":")
            for n in [int(s) for s in sizes.split(",")]:
                X, y = DATA[name](n)
                bounds = pvi_bounds(X, y)
                ls0, sf0, sn0 = initial_guess(X, y)
                kernel = make_kernel(ls0, sf0, sn0, bounds)
                starts_sk = sklearn_starts(kernel, RESTARTS)
                job = {"X": X.tolist(), "y": y.tolist(), "bounds": bounds,
                       "starts": [sk_to_ours(s).tolist() for s in starts_sk],
                       "max_iterations": MAX_ITERATIONS}
                job_path = os.path.join(tmp, f"{name}_{n}.json")
                with open(job_path, "w") as f:
                    json.dump(job, f)
                sk_times, pvi_times = [], []
                sk_last = pvi_last = None
                for r in range(args.rounds):
                    order = ["sk", "pvi"] if r % 2 == 0 else ["pvi", "sk"]
                    for side in order:
                        if side == "sk":
                            secs, gpr = run_sklearn(X, y, bounds)
                            recorded = [s["start"] for s in gpr.starts_]
                            assert all(np.array_equal(a, b) for a, b in zip(recorded, starts_sk)), \
                                "sklearn's starts differ from the ones given to pvi"
                            sk_times.append(secs)
                            sk_last = gpr
                        else:
                            res = run_pvi(exe, job_path)
                            pvi_times.append(res["times_s"][0])
                            pvi_last = res
                lml_sk = float(sk_last.log_marginal_likelihood_value_)
                lml_pvi = float(pvi_last["lml"])
                lml_sk_at_pvi = float(sk_last.log_marginal_likelihood(ours_to_sk(pvi_last["log_params"])))
                scale = max(1.0, abs(lml_sk))
                row = {
                    "data": name, "n": n, "D": X.shape[1], "starts": RESTARTS + 1,
                    "sklearn_s": sk_times, "pvi_s": pvi_times,
                    "sklearn_median_s": float(np.median(sk_times)),
                    "pvi_median_s": float(np.median(pvi_times)),
                    "lml_sklearn": lml_sk, "lml_pvi": lml_pvi, "lml_sklearn_at_pvi": lml_sk_at_pvi,
                    "lml_rel_diff": (lml_pvi - lml_sk) / scale,
                    "lml_eval_rel_diff": (lml_sk_at_pvi - lml_pvi) / scale,
                    "evaluations_sklearn": [s["evaluations"] for s in sk_last.starts_],
                    "evaluations_pvi": [s["evaluations"] for s in pvi_last["starts"]],
                    "gradients_pvi": [s["gradients"] for s in pvi_last["starts"]],
                    "lml_per_start_sklearn": [s["lml"] for s in sk_last.starts_],
                    "lml_per_start_pvi": [s["lml"] for s in pvi_last["starts"]],
                    "stops_pvi": [s["stop"] for s in pvi_last["starts"]],
                    "pvi_threads": pvi_last["threads"],
                }
                row["speedup"] = row["sklearn_median_s"] / row["pvi_median_s"]
                results.append(row)
                print(f"# {name} n={n}: sklearn {row['sklearn_median_s']:.3f} s, pvi {row['pvi_median_s']:.4f} s, "
                      f"x{row['speedup']:.1f}; LML {lml_sk:.9f} / {lml_pvi:.9f}; evaluations "
                      f"{sum(row['evaluations_sklearn'])} / {sum(row['evaluations_pvi'])} values, "
                      f"{sum(row['gradients_pvi'])} gradients", flush=True)

    print(f"# load average {os.getloadavg()[0]:.2f} at end; pvi rayon threads {results[0]['pvi_threads']}")
    print()
    print("| data | n | D | sklearn median (s) | pvi median (s) | sklearn / pvi | LML sklearn | LML pvi "
          "| Δ rel | sklearn LML at pvi's optimum, Δ rel | evaluations sklearn (value + gradient) "
          "| pvi values | pvi gradients |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['data']} | {r['n']} | {r['D']} | {r['sklearn_median_s']:.3f} | {r['pvi_median_s']:.4f} "
              f"| {r['speedup']:.1f}× | {r['lml_sklearn']:.6f} | {r['lml_pvi']:.6f} | {r['lml_rel_diff']:.1e} "
              f"| {r['lml_eval_rel_diff']:.1e} | {sum(r['evaluations_sklearn'])} "
              f"({'/'.join(map(str, r['evaluations_sklearn']))}) | {sum(r['evaluations_pvi'])} "
              f"({'/'.join(map(str, r['evaluations_pvi']))}) | {sum(r['gradients_pvi'])} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"sklearn": sklearn.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
                       "blas": blas, "cpu": cpu, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
