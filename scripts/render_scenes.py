"""Render each task's initial and final scene (scripted optimal plan) to docs/images/.

Usage::

    source scripts/env.sh && python scripts/render_scenes.py [--tasks abcd] [--seed 0]
        [--scale 0.5] [--out docs/images] [--kinect]

Per task: `<task>_initial.png` and `<task>_final.png` from an oblique viewpoint showing the
cell (robot, table, Kinect2 mount), and with `--kinect` also the Kinect2 view
(`<task>_kinect_initial.png`, downscaled colour image).
"""

import argparse
from pathlib import Path
import sys

import numpy as np


def _save_png(path: Path, rgb: np.ndarray) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    plt.imsave(str(path), rgb)


def main(argv=None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--tasks', default='abcd', help='task letters (default abcd)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--scale', type=float, default=0.5,
                    help='resolution factor of 1920x1080 (default 0.5 = 960x540)')
    ap.add_argument('--out', default='docs/images')
    ap.add_argument('--kinect', action='store_true', help='also save the Kinect2 view')
    args = ap.parse_args(argv)
    print('command:', ' '.join([sys.executable] + sys.argv))

    from ocm_core.planner import optimal_plan
    from ocm_learner.envs import ManipulationEnv
    from ocm_learner.rollouts import run_plan
    from ocm_sim.camera import overhead_kinect, overview_camera

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    view = overview_camera(args.scale)
    kinect = overhead_kinect(args.scale)
    for letter in args.tasks:
        env = ManipulationEnv(letter, backend='physics')
        env.reset(seed=args.seed)
        _save_png(out / f'task_{letter}_initial.png', view.render(env.backend.world.client).rgb)
        if args.kinect:
            _save_png(out / f'task_{letter}_kinect_initial.png',
                      kinect.render(env.backend.world.client).rgb)
        plan = optimal_plan(env.task)
        if not env.task.terminate_on_success:
            plan = plan[:1]  # task a: one move is the final configuration
        res = run_plan(env, plan, seed=args.seed)
        if env.task.terminate_on_success:
            # Final picture with the arm at home, out of the way (objects stay put).
            # Through the backend, so that its scene follows the world.
            result = env.backend.execute('arm_init', None)
            if not result.success:
                print(f'task {letter}: arm_init failed: {result.message}', file=sys.stderr)
        _save_png(out / f'task_{letter}_final.png', view.render(env.backend.world.client).rgb)
        if args.kinect:
            _save_png(out / f'task_{letter}_kinect_final.png',
                      kinect.render(env.backend.world.client).rgb)
        print(f'task {letter}: success={res["success"]} steps={res["length"]} -> '
              f'{out}/task_{letter}_initial.png, {out}/task_{letter}_final.png')
        env.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
