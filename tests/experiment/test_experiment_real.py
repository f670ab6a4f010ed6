"""End to end with the real backend (our learners, sb3 peer, planner) on a tiny budget."""

import csv
import json

import pytest

from ocm_experiment import experiment_main

pytest.importorskip('ocm_learner.train')


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_real_backend_tiny_grid(tmp_path, capsys):
    argv = ['--results', str(tmp_path), '--tasks', 'a,b', '--seeds', '2', '--episodes', '8',
            '--peers', '--improvements', '--eval-episodes', '5', '--random-episodes', '3',
            '--only', 'a/mappo-ocm,a/mappo-linear,a/a3c-ocm,a/sb3_maskppo-ocm,b/mappo-ocm+mask']
    assert experiment_main(argv) == 0
    run = tmp_path / 'runs' / 'a' / 'mappo-ocm' / 'seed0'
    for name in ('config.yaml', 'metrics.csv', 'DONE', 'checkpoints/final.pt'):
        assert (run / name).exists(), name
    rows = list(csv.DictReader(open(run / 'metrics.csv')))
    assert [int(r['episode']) for r in rows] == list(range(1, 9))
    peer = tmp_path / 'runs' / 'a' / 'sb3_maskppo-ocm' / 'seed1'
    assert (peer / 'DONE').exists() and (peer / 'checkpoints' / 'final.zip').exists()
    assert len(list(csv.DictReader(open(peer / 'metrics.csv')))) == 8
    ref = json.loads((tmp_path / 'references' / 'a-ocm.json').read_text())
    assert ref['optimal_return'] > ref['random_return']
    ev = json.loads((tmp_path / 'evals' / 'a' / 'a3c-ocm' / 'seed0.json').read_text())
    assert 0.0 <= ev['success_rate'] <= 1.0 and ev['episodes'] == 5
    table = (tmp_path / 'table.md').read_text()
    for row in ('| a | mappo | ocm | 8 | 2 |', '| a | a3c | ocm | 8 | 2 |',
                '| b | mappo + mask | ocm | 8 | 2 |', '| a | sb3_maskppo | ocm | 8 | 2 |'):
        assert row in table
    verdicts = (tmp_path / 'verdicts.md').read_text()
    assert '## OCM learns faster than linear on task a (MAPPO)' in verdicts
    assert '## MAPPO learns faster than A3C on task a (OCM)' in verdicts
    for png in ('fig7_curves_a.png', 'fig8_stats_a.png', 'curves_peers.png',
                'curves_improvements.png'):
        assert (tmp_path / png).stat().st_size > 0
    capsys.readouterr()
    assert experiment_main(argv) == 0  # rerun: everything skipped
    assert 'grid: 0 finished, 13 skipped' in capsys.readouterr().out


def _alive(pid):
    try:
        return 'zombie' not in open(f'/proc/{pid}/status').read()
    except FileNotFoundError:
        return False


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_real_backend_ctrl_c_checkpoints_and_resumes(tmp_path):
    """SIGINT to the command: our learner and the sb3 peer stop, rerun resumes both."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    cmd = [sys.executable, '-m', 'ocm_experiment', '--results', str(tmp_path),
           '--tasks', 'c', '--seeds', '1', '--episodes', '3000', '--peers', '--only',
           'c/mappo-ocm,c/sb3_ppo-ocm', '--no-plots', '--eval-episodes', '3',
           '--random-episodes', '2', '--peer-eval-every', '0']  # no greedy evals: speed
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    ours = tmp_path / 'runs' / 'c' / 'mappo-ocm' / 'seed0'
    peer = tmp_path / 'runs' / 'c' / 'sb3_ppo-ocm' / 'seed0'
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not (
                (ours / 'metrics.csv').exists()
                and (peer / 'checkpoints' / 'latest.json').exists()):
            time.sleep(0.5)
        kids = [int(x) for x in subprocess.run(['ps', '-o', 'pid=', '--ppid', str(proc.pid)],
                                               capture_output=True, text=True).stdout.split()]
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out
    assert kids and not any(_alive(k) for k in kids)
    assert not (ours / 'DONE').exists() and (ours / 'checkpoints' / 'latest.pt').exists()
    assert not (peer / 'DONE').exists()
    assert 'interrupted' in (tmp_path / 'logs' / 'c__mappo-ocm__seed0.log').read_text()
    n_ours = sum(1 for _ in open(ours / 'metrics.csv')) - 1
    assert 0 < n_ours < 3000
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stdout + res.stderr
    for run in (ours, peer):
        rows = list(csv.DictReader(open(run / 'metrics.csv')))
        assert [int(r['episode']) for r in rows] == list(range(1, 3001)), run
    log = (tmp_path / 'logs' / 'c__mappo-ocm__seed0.log').read_text()
    assert log.count('train c/mappo-ocm/seed0') == 2
