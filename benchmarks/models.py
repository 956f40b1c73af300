"""Issue 2 benchmark: introspection models on the seeded synthetic sets, one printed table.

    .venv/bin/python benchmarks/models.py            # median of 3 repeats
    .venv/bin/python benchmarks/models.py --quick    # 1 repeat, smaller memory test
    .venv/bin/python benchmarks/models.py --seeds 200,201,202  # state recovery over seeds only

Fit: D = 13, 5 true states, self-transition 0.97, 10 training and 5 held-out sequences of 1000
samples, three variants (distinct Gaussian, VAR(1), overlapping Gaussian). hmmlearn runs in the
same process as the yardstick: fit-time ratios are against hmmlearn GaussianHMM K=5 (full) on the
same data. Online: per-sample cost of `OnlineFilter.update` (K=5, K=20, D=13, full covariance),
`BatchFilter` over 5 models, `cumulative_log_likelihood` throughput, against a plain vectorised
numpy filter with precomputed Cholesky factors run in the same process (wall and CPU time: the
machine is shared). Memory: peak RSS of a fresh process fitting 10 sequences of 10^4 samples.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import subprocess
import sys
import time

import numpy as np
from sklearn.metrics import adjusted_rand_score

from revertive.models import BatchFilter, GaussianHMM, StickyHDPHMM
from revertive.models.synthetic import make_synthetic


def _median_time(fn, repeats):
    """Median wall time of `fn()` over `repeats` calls, and its last result."""
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def _hmmlearn_fit(K, data, seed=0):
    from hmmlearn import hmm

    logging.getLogger("hmmlearn.base").setLevel(logging.ERROR)
    X = np.concatenate(data.train)
    h = hmm.GaussianHMM(K, "full", n_iter=100, tol=1e-2, random_state=seed)
    return h.fit(X, [len(s) for s in data.train])


def fit_table(repeats: int) -> None:
    print(f"\nFit on synthetic sets (median of {repeats}; ll = held-out log-lik per sample)")
    head = (f"{'set':<12}{'model':<28}{'fit s':>8}{'x hmm5':>8}{'K':>4}{'ll':>10}"
            f"{'ll-true':>9}{'ll-hmm5':>9}{'ARI':>7}")
    print(head)
    print("-" * len(head))
    for variant in ("distinct", "var", "overlapping"):
        data = make_synthetic(variant, random_state=0)
        Xte = np.concatenate(data.test)
        lte = [len(s) for s in data.test]
        n_te = len(Xte)
        truth = np.concatenate(data.test_states)
        true_ll = data.true_model.score(data.test) / n_te
        true_ari = adjusted_rand_score(truth, data.true_model.predict(data.test))
        print(f"{variant:<12}{'true model':<28}{'':>8}{'':>8}{5:>4}{true_ll:>10.3f}"
              f"{0.0:>9.3f}{'':>9}{true_ari:>7.3f}")
        t5, h5 = _median_time(lambda d=data: _hmmlearn_fit(5, d), repeats)
        hmm5_ll = h5.score(Xte, lte) / n_te
        rows = [("hmmlearn GaussianHMM K=5", t5, 5, hmm5_ll, h5.predict(Xte, lte))]
        t10, h10 = _median_time(lambda d=data: _hmmlearn_fit(10, d), repeats)
        rows.append(("hmmlearn GaussianHMM K=10", t10, 10, h10.score(Xte, lte) / n_te,
                     h10.predict(Xte, lte)))
        # revertive's GaussianHMM with its defaults (standardised, floored, tol per sample)
        tr, r5 = _median_time(lambda d=data: GaussianHMM(n_states=5, random_state=0).fit(d.train),
                              repeats)
        rows.append((f"GaussianHMM K=5 (it={r5.n_iter_})", tr, 5, r5.score(data.test) / n_te,
                     r5.predict(data.test)))
        for obs in ("gaussian", "autoregressive"):
            def fit(d=data, o=obs):
                return StickyHDPHMM(observation=o, n_max_states=20, random_state=0).fit(d.train)

            t, m = _median_time(fit, repeats)
            rows.append((f"StickyHDPHMM {obs[:5]} Kmax=20", t, m.n_states_,
                         m.score(data.test) / n_te, m.predict(data.test)))
        for name, t, K, ll, pred in rows:
            print(f"{'':<12}{name:<28}{t:>8.2f}{t / t5:>8.2f}{K:>4}{ll:>10.3f}"
                  f"{ll - true_ll:>9.3f}{ll - hmm5_ll:>9.3f}"
                  f"{adjusted_rand_score(truth, pred):>7.3f}")


def seeds_table(seeds: list[int]) -> None:
    """sHDP-HMM state recovery on the sets of several seeds (issue 20): K and Viterbi ARI."""
    print(f"\nState recovery over seeds {seeds} (Kmax=20, random_state=0; oracle = true model)")
    head = f"{'set':<12}{'seed':>6}{'model':>16}{'K':>4}{'ARI':>7}{'oracle':>8}{'monotone':>10}"
    print(head)
    print("-" * len(head))
    for variant in ("distinct", "var", "overlapping"):
        obs = "autoregressive" if variant == "var" else "gaussian"
        for seed in seeds:
            data = make_synthetic(variant, random_state=seed)
            truth = np.concatenate(data.test_states)
            oracle = adjusted_rand_score(truth, data.true_model.predict(data.test))
            m = StickyHDPHMM(observation=obs, n_max_states=20, random_state=0).fit(data.train)
            elbo = m.elbo_history_
            monotone = bool(np.all(np.diff(elbo) >= -1e-9 * abs(elbo[-1])))
            print(f"{variant:<12}{seed:>6}{obs[:5]:>16}{m.n_states_:>4}"
                  f"{adjusted_rand_score(truth, m.predict(data.test)):>7.3f}{oracle:>8.3f}"
                  f"{monotone!s:>10}")


class _NumpyFilter:
    """Baseline: the plain vectorised numpy filter with precomputed Cholesky factors."""

    def __init__(self, model):
        from revertive.models.base import precision_cholesky

        self.means = model.means_
        self.U, self.logc = precision_cholesky(model.covars_)  # (K, D, D) upper factors
        self.log_start = np.log(model.startprob_)
        self.transmat = model.transmat_
        self.post = None
        self.cum = 0.0

    def update(self, x):
        y = np.matmul((x - self.means)[:, None, :], self.U)[:, 0, :]  # (K, D)
        ll = self.logc - 0.5 * np.sum(y * y, axis=1)
        prior = self.log_start if self.post is None else np.log(self.post @ self.transmat)
        a = prior + ll
        top = a.max()
        e = np.exp(a - top)
        total = e.sum()
        step = top + np.log(total)
        self.post = e / total
        self.cum += step
        return step


def _random_model(rng, K, D=13):
    m = GaussianHMM(n_states=K)
    m.n_states_, m.n_features_ = K, D
    m.startprob_ = np.full(K, 1.0 / K)
    m.transmat_ = np.full((K, K), 0.03 / (K - 1)) + np.eye(K) * (0.97 - 0.03 / (K - 1))
    m.means_ = rng.normal(size=(K, D)) * 2
    B = rng.normal(size=(K, D, D)) / np.sqrt(D)
    m.covars_ = B @ B.transpose(0, 2, 1) + 0.3 * np.eye(D)
    return m


def _per_sample_us(update, X, repeats):
    """Median (wall, CPU) microseconds per call of `update` over the rows of X.

    CPU time (this process only) is printed too: the machine is shared, and under load the wall
    time mostly measures waiting for a core.
    """
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for x in X:
            update(x)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return 1e6 * float(np.median(walls)) / len(X), 1e6 * float(np.median(cpus)) / len(X)


def online_table(repeats: int) -> None:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(20000, 13)) * 2
    print(f"\nOnline scoring, D=13, full covariance (median of {repeats}; wall / CPU time)")
    head = f"{'what':<42}{'revertive':>16}{'numpy':>16}{'ratio':>8}"
    print(head)
    print("-" * len(head))
    for K in (5, 20):
        m = _random_model(rng, K)
        f = m.filter()
        f.update(X[0])  # compile / warm up outside the timing
        ours = _per_sample_us(f.update, X, repeats)
        base = _per_sample_us(_NumpyFilter(m).update, X[:5000], repeats)
        print(f"{f'OnlineFilter.update K={K} (us/sample)':<42}{ours[0]:>8.2f}/{ours[1]:<7.2f}"
              f"{base[0]:>8.2f}/{base[1]:<7.2f}{base[1] / ours[1]:>8.1f}")
    models = [_random_model(rng, K) for K in (5, 10, 20, 5, 10)]
    bf = BatchFilter(models)
    bf.update(X[0])
    ours = _per_sample_us(bf.update, X, repeats)
    np_filters = [_NumpyFilter(m) for m in models]
    base = _per_sample_us(lambda x: [f.update(x) for f in np_filters], X[:3000], repeats)
    print(f"{'BatchFilter 5 models K=5,10,20,5,10 (us)':<42}{ours[0]:>8.2f}/{ours[1]:<7.2f}"
          f"{base[0]:>8.2f}/{base[1]:<7.2f}{base[1] / ours[1]:>8.1f}")
    m5 = _random_model(rng, 5)
    Y = np.tile(X, (10, 1))  # 2e5 samples
    m5.cumulative_log_likelihood(Y[:10])
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        m5.cumulative_log_likelihood(Y)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    print(f"{'cumulative_log_likelihood K=5 (samples/s)':<42}"
          f"{len(Y) / np.median(walls):>8.3g}/{len(Y) / np.median(cpus):<7.3g}")


def _memory_child(n_samples: int) -> None:
    """Run in a fresh process: peak RSS of one fit (10 sequences of n_samples, D=13, Kmax=20)."""
    data = make_synthetic("distinct", n_train=10, n_test=1, n_samples=n_samples, random_state=1)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    m = StickyHDPHMM(n_max_states=20, random_state=0).fit(data.train)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"{before / 1024:.0f} {after / 1024:.0f} {time.perf_counter() - t0:.1f} {m.n_states_}")


def memory_row(n_samples: int) -> None:
    out = subprocess.run(
        [sys.executable, __file__, "--memory-child", str(n_samples)],
        check=True, capture_output=True, text=True,
    ).stdout.split()
    before, after, elapsed, K = out[-4:]
    print(f"\nMemory: fitting 10 x {n_samples} samples (D=13, Kmax=20) in a fresh process: peak "
          f"RSS {after} MiB ({before} MiB after imports and data), {elapsed} s, n_states_={K}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 repeat, smaller memory test")
    parser.add_argument("--memory-child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--seeds", default=None,
                        help="only the state-recovery table over these comma-separated seeds")
    args = parser.parse_args()
    if args.memory_child:
        _memory_child(args.memory_child)
        return
    if args.seeds:
        seeds_table([int(s) for s in args.seeds.split(",")])
        return
    repeats = 1 if args.quick else 3
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    fit_table(repeats)
    online_table(repeats)
    memory_row(2000 if args.quick else 10000)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
