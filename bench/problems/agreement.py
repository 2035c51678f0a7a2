"""The agreement set: the committed QPs (5) with exact answers that `dualnet-bench check` holds
every solver to, spanning the envelope the grid runs.

Two parts, both seeded, so `build()` gives the same arrays every time and `save()` the same
bytes (`python -m bench.problems.agreement bench/data/agreement.npz`):

- the scenarios' own QPs, a few per benchmark set (paper tasks, random teams, pose tasks on
  real arms with Remark 1's asymmetric bounds, the near-singular team), each with the two
  earlier QPs of its rollout, and three infeasible ones (a team asked to go 100x too fast);
- envelope items drawn directly: teams of up to k = 64 arms and m = 30 joints (mixed teams,
  arms past the fourth and joints past the eighth with active bounds), asymmetric bounds
  active on both sides, n = 6 pose rows, near-singular arms and infeasible arms placed late in
  the team. Each comes with two earlier QPs along a smooth drift, for the warm sequence.
"""

from __future__ import annotations

import io
import sys
import tempfile
import zipfile
from importlib import resources
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench.problems.generator import HISTORY, benchmark_set, concat_sets, problem_set
from bench.problems.sets import ProblemItem, ProblemSet
from solvers.exact import solve_module, solve_modules
from solvers.problem import CoopQP

AGREEMENT_PATH = "data/agreement.npz"

#: (scenario, k, m, items) of the scenario part, each a benchmark_set over one lap (eta as
#: the grid sets it).
SCENARIO_PARTS = (("transport", None, None, 3), ("tracking", None, None, 3),
                  ("random", 1, 4, 2), ("random", 4, 7, 2), ("random", 3, (4, 6, 7), 3),
                  ("random", 2, (5, 8), 2), ("pandas_tray", None, None, 3),
                  ("ur5_trio", None, None, 2), ("baxter_box", None, None, 2),
                  ("real_random", 3, None, 2), ("pandas_points", None, None, 2),
                  ("singular", None, None, 2))

#: (label, n, joint counts, seed, infeasible arm or None, near-singular arm or None).
ENVELOPE = (
    ("mixed8", 3, (7, 9, 30, 12, 4, 16, 8, 25), 1, None, None),
    ("wide6", 3, (30, 30, 10, 9, 30, 12), 2, None, None),
    ("pose6", 6, (7, 12, 30, 9, 6, 18), 3, None, None),
    ("singular5", 3, (6, 7, 9, 12, 10), 4, None, 4),
    ("k64", 3, tuple(30 if i == 40 else (5, 6, 7, 9, 12)[i % 5] for i in range(64)), 5,
     None, None),
    ("pose64", 6, tuple(7 if i % 3 else 9 for i in range(64)), 6, None, None),
    ("infeasible7", 3, (6, 9, 7, 10, 8, 12, 30), 7, 6, None),
    ("infeasible64", 6, (7,) * 64, 8, 50, None),
)
#: sigma_n / sigma_1 of a near-singular envelope arm.
SINGULAR = 1e-2
#: The earlier QPs of an envelope item drift by this much (relative) per period.
DRIFT = 0.01


def build() -> ProblemSet:
    """The whole agreement set (scenario part, then the envelope), single-threaded BLAS so the
    same machine gives the same bits."""
    with threadpool_limits(1):
        parts = [benchmark_set(name, k, m, count=count)
                 for name, k, m, count in SCENARIO_PARTS]
        parts.append(problem_set("random", period_s=0.01, count=3, k=2, m=6, speed_scale=100.0))
        parts.append(ProblemSet("envelope", 0.01, [envelope_item(*spec) for spec in ENVELOPE],
                                {"envelope": [list(spec[:2]) for spec in ENVELOPE]}))
    return concat_sets("agreement", parts)


def load() -> ProblemSet:
    """The committed set (bench/data/agreement.npz)."""
    with resources.as_file(resources.files("bench") / AGREEMENT_PATH) as path:
        return ProblemSet.load(path)


def save(pset: ProblemSet, path: str | Path) -> None:
    """`pset` as .npz with every zip entry's time stamp fixed: the same set gives the same
    bytes (numpy stamps entries with the current time)."""
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "set.npz"
        pset.save(raw)
        out = io.BytesIO()
        with zipfile.ZipFile(raw) as src, zipfile.ZipFile(out, "w") as dst:
            for info in sorted(src.infolist(), key=lambda i: i.filename):
                fixed = zipfile.ZipInfo(info.filename, date_time=(1980, 1, 1, 0, 0, 0))
                fixed.compress_type = zipfile.ZIP_DEFLATED
                dst.writestr(fixed, src.read(info.filename))
    Path(path).write_bytes(out.getvalue())


def envelope_item(label: str, n: int, ms: tuple[int, ...], seed: int,
                  infeasible: int | None = None, singular: int | None = None) -> ProblemItem:
    """One drawn team QP (5) with its exact answer and the HISTORY QPs before it."""
    rng = np.random.default_rng(seed)
    base = [_arm(rng, n, m, i == singular) for i, m in enumerate(ms)]
    drift = [(rng.standard_normal((n, m)), rng.standard_normal(n)) for m in ms]
    qps = [_team(base, drift, DRIFT * (step - HISTORY), infeasible)
           for step in range(HISTORY + 1)]
    qp = qps[-1]
    sols = solve_modules(qp.jacobians, qp.targets, qp.lower, qp.upper)
    name = f"envelope-{label}-k{qp.k}-n{n}-{seed:04d}"
    if any(not s.feasible for s in sols):
        if infeasible is None or any(s.status == "unconverged" for s in sols):
            raise RuntimeError(f"{name}: the exact reference did not certify the team")
        return ProblemItem(name, qp, None, _zeros(ms), 0.0, history=tuple(qps[:-1]))
    if infeasible is not None:
        raise RuntimeError(f"{name}: meant to be infeasible, but the reference solved it")
    x = np.concatenate([s.theta_dot for s in sols])
    y = np.concatenate([s.lam for s in sols])
    z = np.concatenate([s.mu for s in sols])
    return ProblemItem(name, qp, x, _zeros(ms), 0.0, y, z, tuple(qps[:-1]))


def _zeros(ms: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    return tuple(np.zeros(m) for m in ms)


def _arm(rng: np.random.Generator, n: int, m: int, singular: bool) -> tuple:
    """(J, v, lower, upper) of one arm: the bounds asymmetric and cut so that about a third of
    the joints of the unbounded min-norm answer press one (both sides occur)."""
    J = rng.standard_normal((n, m)) / np.sqrt(m)
    if singular:  # sigma_n = SINGULAR sigma_1: a stretched-out arm
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        s[-1] = SINGULAR * s[0]
        J = (U * s) @ Vt
    v = rng.standard_normal(n)
    free = np.linalg.lstsq(J, v, rcond=None)[0]
    scale = np.abs(free) * rng.uniform(0.5, 1.6, m) + 0.05 * np.max(np.abs(free))
    lower = -scale * rng.uniform(0.6, 1.4, m)
    upper = scale * rng.uniform(0.6, 1.4, m)
    for _ in range(40):  # widen until feasible with room to spare (DRIFT moves the QP)
        if solve_module(J, v, lower * (1 - 4 * DRIFT), upper * (1 - 4 * DRIFT)).feasible:
            break
        lower, upper = 1.2 * lower, 1.2 * upper
    return J, v, lower, upper


def _team(base: list[tuple], drift: list[tuple], shift: float,
          infeasible: int | None) -> CoopQP:
    """The team at a drift of `shift`; arm `infeasible` asked to go 100x too fast."""
    jacs, targets, lows, highs = [], [], [], []
    for i, ((J, v, lo, hi), (dJ, dv)) in enumerate(zip(base, drift, strict=True)):
        jacs.append(J + shift * np.linalg.norm(J) / np.sqrt(J.size) * dJ)
        targets.append((v + shift * dv) * (100.0 if i == infeasible else 1.0))
        lows.append(lo)
        highs.append(hi)
    return CoopQP(tuple(jacs), np.array(targets), tuple(lows), tuple(highs))


def main(argv: list[str] | None = None) -> int:
    """Rebuild the set: `python -m bench.problems.agreement [PATH]` (default: the packaged
    bench/data/agreement.npz)."""
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else Path(__file__).resolve().parents[1] / AGREEMENT_PATH
    pset = build()
    save(pset, path)
    print(f"wrote {len(pset)} problems to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
