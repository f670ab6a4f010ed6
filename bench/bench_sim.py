"""Benchmark of the PyBullet cell and skills.

Prints: physics steps per second, IK time per call, wall-clock and simulated time per
skill, and the success rate of the scripted optimal plan (ocm_core.planner) in the
physics environment over `--seeds` seeds per task (default 100).

    PYTHONPATH=ros2_ws/src/ocm_learner:ros2_ws/src/ocm_sim:ros2_ws/src/ocm_skills:\
ros2_ws/src/ocm_perception .venv/bin/python bench/bench_sim.py [--seeds 100] [--tasks abcd]
"""

import argparse
from collections import defaultdict
import json
import os
import platform
import sys
import time

import numpy as np


def _nproc() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


def bench_physics(steps: int) -> dict:
    """Raw stepping speed of the task d world (UR5 holding still, six cubes at rest)."""
    from ocm_core.task import load_task
    from ocm_sim.world import World

    task = load_task('d')
    w = World(task)
    w.reset(scene=task.sample_initial_scene(np.random.default_rng(0)))
    t0 = time.perf_counter()
    w.step(steps)
    dt = time.perf_counter() - t0
    w.close()
    return {'steps': steps, 'wall_s': dt, 'steps_per_s': steps / dt}


def bench_ik(calls: int) -> dict:
    """IK per call for random top-down targets in the placement region, seeded at home."""
    from ocm_core import cell
    from ocm_sim.world import World
    from ocm_skills.ik import IKSolver

    w = World(objects=[])
    home = w.home_configuration
    w.close()
    ik = IKSolver()
    rng = np.random.default_rng(0)
    times, ok, err = [], 0, []
    for _ in range(calls):
        target = [rng.uniform(0.35, 0.65), rng.uniform(-0.25, 0.25), rng.uniform(0.03, 0.35)]
        t0 = time.perf_counter()
        res = ik.solve(target, cell.EE_DOWN_QUATERNION, home)
        times.append(time.perf_counter() - t0)
        ok += res.success
        err.append(res.position_error)
    ik.close()
    times = np.array(times) * 1e3
    return {'calls': calls, 'mean_ms': float(times.mean()), 'p50_ms': float(np.median(times)),
            'p99_ms': float(np.percentile(times, 99)), 'success': ok / calls,
            'max_residual_mm': float(np.max(err) * 1e3)}


def bench_skills(seeds: int) -> dict:
    """Each skill on its own (task b world): move, pick, place, arm_init per seed.

    Also the physics rate with the robot moving (steps taken / wall time in the skills).
    """
    from ocm_core.task import load_task
    from ocm_perception.scene_builder import scene_from_world
    from ocm_sim.world import World
    from ocm_skills.ik import IKSolver
    from ocm_skills.sim_arm import SimArm
    from ocm_skills.skills import SkillExecutor

    task = load_task('b')
    w = World(task)
    ex = SkillExecutor(SimArm(w), IKSolver())
    stats = defaultdict(lambda: {'wall': [], 'sim': [], 'ok': 0})
    steps, wall = 0, 0.0
    for seed in range(seeds):
        w.reset(scene=task.sample_initial_scene(np.random.default_rng(seed)))
        for skill, oid in (('move', 'red_cube'), ('pick', 'yellow_cube'),
                           ('place', 'red_cube'), ('arm_init', None)):
            s0 = w.step_count
            res = ex.execute(skill, oid, scene_from_world(w, task))
            steps += w.step_count - s0
            wall += res.wall_time
            st = stats[skill]
            st['wall'].append(res.wall_time)
            st['sim'].append(res.duration)
            st['ok'] += res.success
    w.close()
    ex.ik.close()
    out = {k: {'n': len(v['wall']), 'success': v['ok'], 'wall_ms_mean': 1e3 * np.mean(v['wall']),
               'sim_s_mean': float(np.mean(v['sim'])), 'sim_s_max': float(np.max(v['sim']))}
           for k, v in stats.items()}
    return {'skills': out, 'steps_per_s_moving': steps / max(wall, 1e-9)}


def bench_plans(tasks: str, seeds: int) -> dict:
    """Scripted optimal plans in the physics env: success rate and per-skill timings."""
    from ocm_core.planner import optimal_plan
    from ocm_learner.envs import ManipulationEnv

    out = {}
    skill_stats = defaultdict(lambda: {'wall': [], 'sim': []})
    ik_calls, ik_time = 0, 0.0
    for letter in tasks:
        env = ManipulationEnv(letter, backend='physics')
        plan = optimal_plan(env.task)
        wins, failures = 0, []
        steps0 = 0
        t0 = time.perf_counter()
        sim_total = 0.0
        for seed in range(seeds):
            env.reset(seed=seed)
            info = {'success': False}
            for action in plan:
                _, _, term, trunc, info = env.step(np.array(action))
                res = env.last_result
                if res is not None:
                    skill_stats[res.skill]['wall'].append(res.wall_time)
                    skill_stats[res.skill]['sim'].append(res.duration)
                    sim_total += res.duration
                if term or trunc:
                    break
            steps0 += env.backend.world.step_count
            wins += bool(info['success'])
            if not info['success']:
                failures.append((seed, info.get('outcome_name'), info.get('message')))
        wall = time.perf_counter() - t0
        ik_calls += env.backend.ik.calls
        ik_time += env.backend.ik.total_time
        out[letter] = {'seeds': seeds, 'successes': wins, 'rate': wins / seeds,
                       'wall_s': wall, 'wall_per_episode_s': wall / seeds,
                       'sim_per_episode_s': sim_total / seeds, 'failures': failures[:10]}
        env.close()
    skills = {k: {'n': len(v['wall']), 'wall_ms_mean': 1e3 * float(np.mean(v['wall'])),
                  'sim_s_mean': float(np.mean(v['sim'])),
                  'sim_s_max': float(np.max(v['sim']))}
              for k, v in sorted(skill_stats.items())}
    return {'plans': out, 'skills': skills,
            'ik_in_skills': {'calls': ik_calls, 'mean_ms': 1e3 * ik_time / max(1, ik_calls)}}


def main(argv=None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description='PyBullet cell and skill benchmark')
    ap.add_argument('--tasks', default='abcd', help='task letters (default abcd)')
    ap.add_argument('--seeds', type=int, default=100, help='seeds per task (default 100)')
    ap.add_argument('--physics-steps', type=int, default=4800)
    ap.add_argument('--ik-calls', type=int, default=500)
    ap.add_argument('--skill-seeds', type=int, default=20,
                    help='seeds of the per-skill benchmark (task b)')
    ap.add_argument('--json', help='also write the results to this file')
    args = ap.parse_args(argv)
    print('command:', ' '.join([sys.executable] + sys.argv))
    print(f'nproc: {_nproc()}  python {platform.python_version()}  {platform.machine()}')
    import pybullet

    print(f'pybullet API {pybullet.getAPIVersion()}')
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass

    phys = bench_physics(args.physics_steps)
    print(f'\nphysics (task d world, 240 Hz): {phys["steps_per_s"]:.0f} steps/s '
          f'({phys["steps"]} steps in {phys["wall_s"]:.2f} s; '
          f'{phys["steps_per_s"] / 240:.1f}x real time)')
    ik = bench_ik(args.ik_calls)
    print(f'IK ({ik["calls"]} random targets from home): mean {ik["mean_ms"]:.2f} ms, '
          f'p50 {ik["p50_ms"]:.2f} ms, p99 {ik["p99_ms"]:.2f} ms, success {ik["success"]:.3f}, '
          f'max residual {ik["max_residual_mm"]:.3f} mm')
    sk = bench_skills(args.skill_seeds)
    print(f'physics with the arm moving (inside the skills): {sk["steps_per_s_moving"]:.0f} '
          f'steps/s (IK and control included)')
    print(f'\nper skill (task b, {args.skill_seeds} seeds: move red, pick yellow, place on red, '
          'arm_init):')
    print(f'  {"skill":9s} {"ok":>7s} {"wall ms":>9s} {"sim s":>7s} {"sim max":>8s}')
    for k, v in sk['skills'].items():
        print(f'  {k:9s} {v["success"]:3d}/{v["n"]:<3d} {v["wall_ms_mean"]:9.1f} '
              f'{v["sim_s_mean"]:7.2f} {v["sim_s_max"]:8.2f}')
    if args.seeds <= 0:
        return 0
    plans = bench_plans(args.tasks, args.seeds)
    print(f'\nIK inside the skills: {plans["ik_in_skills"]["calls"]} calls, mean '
          f'{plans["ik_in_skills"]["mean_ms"]:.2f} ms')
    print('\nper skill (all scripted plans; task a repeats a zero-length move 39 times):')
    print(f'  {"skill":9s} {"n":>6s} {"wall ms":>9s} {"sim s":>7s} {"sim max":>8s}')
    for k, v in plans['skills'].items():
        print(f'  {k:9s} {v["n"]:6d} {v["wall_ms_mean"]:9.1f} {v["sim_s_mean"]:7.2f} '
              f'{v["sim_s_max"]:8.2f}')
    print('\nscripted optimal plan in physics:')
    print(f'  {"task":5s} {"success":>12s} {"rate":>6s} {"wall/ep s":>10s} {"sim/ep s":>9s}')
    for letter, v in plans['plans'].items():
        print(f'  {letter:5s} {v["successes"]:5d}/{v["seeds"]:<6d} {v["rate"]:6.2f} '
              f'{v["wall_per_episode_s"]:10.2f} {v["sim_per_episode_s"]:9.1f}')
        for f in v['failures']:
            print(f'        failed seed {f[0]}: {f[1]} {f[2]}')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump({'physics': phys, 'ik': ik, 'skill_bench': sk, **plans}, fh, indent=2,
                      default=float)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
