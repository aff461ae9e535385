"""Training-time and accuracy benchmark: our LinearChainCRF against CRFsuite on the same data.

    python -m tools.bench_crf --sequences 8 --steps 1500 --features 40

Data: sticky-transition hidden Markov chains with noisy Gaussian observations (only a few feature
dimensions carry the label). CRFsuite gets the same standardised features plus a constant-1 attribute and
c2 = l2 / 2, which makes both objectives identical up to our start weights.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from models.crf import LinearChainCRF


def sticky_hmm_sequences(
    *,
    n_sequences: int,
    n_steps: int,
    n_features: int,
    n_labels: int = 3,
    stay_prob: float = 0.97,
    noise_std: float = 2.0,
    seed: int = 0,
    task_seed: int = 0,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Sequences X (n_steps, n_features) and labels y (n_steps,) from a sticky Markov chain.

    Each label has a random mean in the first min(n_features, 2 * n_labels) dimensions; observations are
    that mean plus isotropic Gaussian noise of `noise_std`, so single frames are ambiguous and the
    transitions carry real information. `task_seed` fixes the label means (the same task for training and
    test data); `seed` draws the sequences.
    """
    informative = min(n_features, 2 * n_labels)
    means = np.zeros((n_labels, n_features))
    means[:, :informative] = np.random.default_rng(task_seed).normal(size=(n_labels, informative))
    rng = np.random.default_rng(seed + 1_000_003)
    xs, ys = [], []
    for _ in range(n_sequences):
        y = np.empty(n_steps, dtype=np.int64)
        y[0] = rng.integers(n_labels)
        switch = rng.random(n_steps) > stay_prob
        jumps = rng.integers(1, n_labels, size=n_steps)
        for t in range(1, n_steps):
            y[t] = (y[t - 1] + jumps[t]) % n_labels if switch[t] else y[t - 1]
        xs.append(means[y] + noise_std * rng.normal(size=(n_steps, n_features)))
        ys.append(y)
    return xs, ys


def crfsuite_items(z: np.ndarray) -> list[dict[str, float]]:
    """(T,D) features -> CRFsuite items with named real-valued attributes plus a constant bias."""
    names = [f"f{j}" for j in range(z.shape[1])]
    return [dict(zip(names, row, strict=True)) | {"bias": 1.0} for row in z.tolist()]


def train_crfsuite(
    z_list: list[np.ndarray], y_list: list[np.ndarray], *, c2: float, max_iter: int, model_path: str
) -> tuple[float, float]:
    """Train CRFsuite L-BFGS; -> (seconds spent adding data, seconds in train())."""
    import pycrfsuite

    t0 = time.perf_counter()
    trainer = pycrfsuite.Trainer(algorithm="lbfgs", verbose=False)
    trainer.set_params(
        {
            "c1": 0.0,
            "c2": c2,
            "max_iterations": max_iter,
            "feature.minfreq": -1e9,
            "feature.possible_states": True,
            "feature.possible_transitions": True,
        }
    )
    for z, y in zip(z_list, y_list, strict=True):
        trainer.append(crfsuite_items(z), [str(v) for v in y])
    t1 = time.perf_counter()
    trainer.train(model_path)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1


def crfsuite_predict(z_list: list[np.ndarray], model_path: str) -> list[np.ndarray]:
    import pycrfsuite

    tagger = pycrfsuite.Tagger()
    tagger.open(model_path)
    out = [np.array([int(v) for v in tagger.tag(crfsuite_items(z))]) for z in z_list]
    tagger.close()
    return out


def accuracy(pred: list[np.ndarray], truth: list[np.ndarray]) -> float:
    return float(np.mean(np.concatenate(pred) == np.concatenate(truth)))


def online_step_us(model: LinearChainCRF, x: np.ndarray, method: str) -> float:
    """Mean wall time of one OnlineDecoder.step over the rows of x (T,D), in microseconds."""
    dec = model.online(method)
    rows = list(x)
    t0 = time.perf_counter()
    for row in rows:
        dec.step(row)
    return (time.perf_counter() - t0) / len(rows) * 1e6


def main(argv: list[str] | None = None) -> None:
    import os
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=8)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--features", type=int, default=40)
    ap.add_argument("--l2", type=float, default=1.0)
    ap.add_argument("--max-iter", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    kw = {"n_sequences": args.sequences, "n_steps": args.steps, "n_features": args.features}
    x_tr, y_tr = sticky_hmm_sequences(**kw, seed=args.seed)
    x_te, y_te = sticky_hmm_sequences(**kw, seed=args.seed + 1)

    # standardisation statistics depend on the training data only; CRFsuite sees exactly our inputs
    scaler = LinearChainCRF(max_iter=1).fit(x_tr, y_tr)
    z_tr = [scaler._standardise(x) for x in x_tr]
    z_te = [scaler._standardise(x) for x in x_te]
    ours_s, ours_cpu, runs = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.crfsuite")
        # interleaved repeats, so load from other processes hits both sides alike
        for _ in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            model = LinearChainCRF(l2=args.l2, max_iter=args.max_iter).fit(x_tr, y_tr)
            ours_s.append(time.perf_counter() - t0)
            ours_cpu.append(time.process_time() - c0)
            c0 = time.process_time()
            add, train = train_crfsuite(z_tr, y_tr, c2=args.l2 / 2, max_iter=args.max_iter, model_path=path)
            runs.append((add, train, time.process_time() - c0))
        theirs_acc = accuracy(crfsuite_predict(z_te, path), y_te)
    ours_acc = accuracy(model.predict(x_te), y_te)
    add_s = min(r[0] for r in runs)
    train_s = min(r[1] for r in runs)
    theirs_cpu = min(r[2] for r in runs)

    ours = min(ours_s)
    print(f"data: {args.sequences} sequences x {args.steps} steps x D={args.features}, M=3, l2={args.l2}")
    print(f"ours      fit: {ours:.3f} s  ({model.n_iter_} L-BFGS iterations)  accuracy {ours_acc:.4f}")
    print(f"crfsuite  train(): {train_s:.3f} s  (+ {add_s:.3f} s building items)  accuracy {theirs_acc:.4f}")
    print(f"ratio ours / crfsuite train(): {ours / train_s:.2f}   vs train()+items: {ours / (train_s + add_s):.2f}")
    print(f"CPU time: ours {min(ours_cpu):.3f} s, crfsuite train()+items {theirs_cpu:.3f} s")
    for method in ("filter", "prefix-viterbi"):
        print(f"online step ({method}): {online_step_us(model, x_te[0], method):.1f} us")


if __name__ == "__main__":
    main()
