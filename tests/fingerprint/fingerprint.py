"""Fingerprints of seeded behaviour, recorded before the architecture move (issue 9).

A fingerprint is what the same command must reproduce after code moves:
- short MAPPO and PPO trainings on tasks a and b: the hash of ``metrics.csv`` without its
  wall-clock column (bit for bit) and a summary of the final actor and critic weights
  (`weight_summary`, compared within `WEIGHT_TOLERANCE` by `fingerprint_differences`):
  another CPU rounds torch's kernels differently in the last bits (the machine of
  2026-12-22 reproduced every metrics row and not one weights hash of the reference);
- the scripted optimal plan of every task on a few seeds, in the abstract and the physics
  backend: the rounded object positions after each step, hashed, and each step's outcome.

``python tests/fingerprint/fingerprint.py --write`` records ``reference.json``;
``tests/fingerprint/test_fingerprint.py`` compares today's code with it.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
from pathlib import Path
import sys
import tempfile

import numpy as np

REFERENCE = Path(__file__).with_name('reference.json')
#: (task, algo, episodes): a few updates each, seconds per run.
TRAININGS = (('a', 'mappo', 20), ('a', 'ppo', 20), ('b', 'mappo', 30), ('b', 'ppo', 30))
PLAN_TASKS = ('a', 'b', 'c', 'd')
PLAN_SEEDS = (0, 1)
#: Physics positions are rounded to 0.1 mm before hashing (same machine, same wheels:
#: bit-exact anyway; the rounding keeps the hash about the scene, not the last ulp).
DECIMALS = {'abstract': 9, 'physics': 4}


#: Tolerance of the weight summaries, relative to each tensor's norm (a sum that nearly
#: cancels, or one small weight, is no scale of its own). Measured 2026-12-22 with
#: `weight_deviation` on the reference runs: torch's non-vectorised kernels
#: (ATEN_CPU_CAPABILITY=default, a stand-in for another CPU) moved them by up to 6.9e-6
#: (a/ppo), a learning rate 1e-4 larger (b/mappo, learning_rate=0.0010001) by 2.1e-4
#: while every metrics row stayed the same.
WEIGHT_TOLERANCE = 3e-5


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def training_fingerprint(task: str, algo: str, episodes: int, seed: int = 0) -> dict:
    """{'episodes': rows, 'metrics': hash of metrics.csv minus wall_time, 'weights':
    `weight_summary` of the final actor and critic}."""
    import torch

    from ocm_learner.algos.checkpoint import load_checkpoint
    from ocm_learner.train import run_training

    with tempfile.TemporaryDirectory() as tmp:
        run = run_training(task, algo, 'ocm', seed, Path(tmp) / 'run', episodes=episodes,
                           progress=False, resume=False)
        with open(run / 'metrics.csv', newline='') as f:
            rows = [{k: v for k, v in row.items() if k != 'wall_time'}
                    for row in csv.DictReader(f)]
        buf = io.StringIO()
        for row in rows:
            buf.write(','.join(f'{k}={row[k]}' for k in sorted(row)) + '\n')
        learner = load_checkpoint(run / 'checkpoints' / 'final.pt')['learner']
        tensors = [tensor.detach().cpu().to(torch.float64).numpy()
                   for part in ('actor', 'critic')
                   for tensor in learner[part].values()]  # definition order
        return {'episodes': len(rows), 'metrics': _sha(buf.getvalue().encode()),
                'weights': weight_summary(tensors)}


def weight_summary(tensors) -> list[list[float]]:
    """Per tensor (in order): [sum, sum of squares, first value, last value]."""
    return [[float(t.sum()), float((t * t).sum()), float(t.flat[0]), float(t.flat[-1])]
            for t in tensors]


def fingerprint_differences(got: dict, want: dict) -> list[str]:
    """What differs between two training fingerprints (empty: the same): episodes and
    metrics exactly, the weight summaries within `WEIGHT_TOLERANCE`."""
    out = [f'{key}: {got.get(key)!r} != {want[key]!r}' for key in ('episodes', 'metrics')
           if got.get(key) != want[key]]
    a, b = got.get('weights'), want['weights']
    if not isinstance(a, list) or np.shape(a) != np.shape(b):
        out.append(f'weights: {a!r} has another shape than {b!r}')
        return out
    worst = float(np.max(weight_deviation(np.asarray(a, float), np.asarray(b, float))))
    if not worst <= WEIGHT_TOLERANCE:
        out.append(f'weights: summaries differ by {worst:.3g} of their tensor norm (limit '
                   f'{WEIGHT_TOLERANCE:g})')
    return out


def weight_deviation(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """(T, 4) summaries -> (T, 4) differences: the sums of squares relative to their
    own, the sum, first and last value relative to the tensor's norm (sqrt of the sum of
    squares; 1 for an all-zero tensor)."""
    norm = np.sqrt(np.maximum(want[:, 1], 0.0))
    norm = np.where(norm > 0.0, norm, 1.0)
    out = np.abs(got - want) / norm[:, None]
    out[:, 1] = np.abs(got[:, 1] - want[:, 1]) / np.where(want[:, 1] > 0.0, want[:, 1], 1.0)
    return out


def _make_env(task: str, backend: str):
    from ocm_learner.envs import make_env

    return make_env(task, backend=backend).unwrapped


def plan_fingerprint(task: str, backend: str, seeds=PLAN_SEEDS) -> dict:
    """Per seed: the outcome names of the plan's steps and a hash of the scenes."""
    from ocm_core.planner import optimal_plan

    env = _make_env(task, backend)
    out = {}
    try:
        plan = optimal_plan(env.task)
        for seed in seeds:
            env.reset(seed=seed)
            digest = hashlib.sha256()
            outcomes = []
            for action in plan:
                _obs, reward, terminated, truncated, info = env.step(action)
                scene = env.true_scene if hasattr(env, 'true_scene') else env.scene
                digest.update(np.round(np.asarray(scene.positions, np.float64),
                                       DECIMALS[backend]).tobytes())
                digest.update(f'{reward:.6f}'.encode())
                outcomes.append(info['outcome_name'])
                if terminated or truncated:
                    break
            out[str(seed)] = {'outcomes': outcomes, 'scenes': digest.hexdigest()[:16]}
    finally:
        env.close()
    return out


def compute(physics: bool = True) -> dict:
    result = {'trainings': {f'{t}/{a}': training_fingerprint(t, a, n)
                            for t, a, n in TRAININGS},
              'plans': {}}
    for backend in ('abstract', 'physics') if physics else ('abstract',):
        result['plans'][backend] = {t: plan_fingerprint(t, backend) for t in PLAN_TASKS}
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--write', action='store_true', help=f'record {REFERENCE.name}')
    parser.add_argument('--trainings-only', action='store_true',
                        help='with --write: record the trainings, keep the plans')
    args = parser.parse_args(argv)
    if args.trainings_only:
        result = json.loads(REFERENCE.read_text())
        result['trainings'] = compute(physics=False)['trainings']
    else:
        result = compute()
    text = json.dumps(result, indent=1, sort_keys=True) + '\n'
    if args.write:
        REFERENCE.write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
