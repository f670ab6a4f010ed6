"""Scheduling, skip and resume logic of the runner, with the fake backend."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import fake_backend
import pytest

from ocm_experiment import grid, runner

BACKEND = 'fake_backend'


def _calls(results: Path) -> list[str]:
    p = results / 'calls.log'
    return p.read_text().split('\n')[:-1] if p.exists() else []


def test_core_budget():
    assert runner.core_budget() == min(2, os.cpu_count())
    assert runner.core_budget(1) == 1
    assert runner.core_budget(10 ** 6) == os.cpu_count()


def test_plan_jobs_costs_and_skip(tmp_path):
    specs = grid.build_grid(tasks=['a'], seeds=1, episodes=10, only=['a/mappo-ocm', 'a/a3c-ocm'])
    jobs, skipped = runner.plan_jobs(specs, tmp_path, 2, fake_backend)
    assert [j.kind for j in jobs] == ['reference', 'run', 'run'] and not skipped
    assert {j.name: j.cost for j in jobs}['a/a3c-ocm/seed0'] == 2
    jobs, _ = runner.plan_jobs(specs, tmp_path, 1, fake_backend)  # capped at the budget
    assert max(j.cost for j in jobs) == 1
    run_dir = runner.run_dir_of(tmp_path, specs[0])
    run_dir.mkdir(parents=True)
    (run_dir / 'DONE').write_text('')
    jobs, skipped = runner.plan_jobs(specs, tmp_path, 2, fake_backend)
    assert specs[0].run_id not in skipped  # trained but not evaluated -> still a job
    runner.write_json_atomic(runner.eval_path_of(tmp_path, specs[0]), {'success_rate': 1.0})
    jobs, skipped = runner.plan_jobs(specs, tmp_path, 2, fake_backend)
    assert specs[0].run_id in skipped and specs[0].run_id not in [j.name for j in jobs]


def test_run_grid_skips_finished_and_resumes_crashed(tmp_path, monkeypatch):
    specs = grid.build_grid(tasks=['b'], seeds=2, episodes=30)
    monkeypatch.setenv('FAKE_FAIL_AT', '12')
    s1 = runner.run_grid(specs, tmp_path, workers=2, backend=BACKEND, log=lambda m: None)
    # Two workers: the reference jobs finish in either order.
    assert len(s1.failed) == 4 and sorted(s1.finished) == ['ref/b-linear', 'ref/b-ocm']
    assert all(not runner.is_trained(tmp_path, s) for s in specs)
    assert all('fake crash' in runner.log_path_of(tmp_path, s.run_id).read_text() for s in specs)
    monkeypatch.delenv('FAKE_FAIL_AT')
    s2 = runner.run_grid(specs, tmp_path, workers=2, backend=BACKEND, log=lambda m: None)
    assert not s2.failed and len(s2.finished) == 4 and len(s2.skipped) == 2
    calls = _calls(tmp_path)
    for s in specs:  # second call resumed from the checkpoint at episode 10
        assert [c for c in calls if c.startswith(s.run_id)] == [
            f'{s.run_id} start=0', f'{s.run_id} start=10']
        eps = fake_backend.curve(s).size
        rows = (runner.run_dir_of(tmp_path, s) / 'metrics.csv').read_text().split('\n')[1:-1]
        assert [int(r.split(',')[0]) for r in rows] == list(range(1, eps + 1))
    s3 = runner.run_grid(specs, tmp_path, workers=2, backend=BACKEND, log=lambda m: None)
    assert not s3.finished and len(s3.skipped) == 6
    assert len(_calls(tmp_path)) == 8


def _alive(pid: int) -> bool:
    try:
        return 'zombie' not in Path(f'/proc/{pid}/status').read_text()
    except FileNotFoundError:
        return False


def _children(pid: int) -> list[int]:
    out = subprocess.run(['ps', '-o', 'pid=', '--ppid', str(pid)], capture_output=True,
                         text=True).stdout
    return [int(x) for x in out.split()]


@pytest.mark.timeout(120)
def test_ctrl_c_stops_workers_and_rerun_resumes(tmp_path):
    env = dict(os.environ, FAKE_EPISODE_SLEEP='0.05',
               PYTHONPATH=os.pathsep.join(sys.path))
    cmd = [sys.executable, '-m', 'ocm_experiment', '--results', str(tmp_path),
           '--tasks', 'b', '--seeds', '1', '--episodes', '400', '--backend', BACKEND,
           '--no-plots']
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        deadline = time.time() + 60
        ck = tmp_path / 'runs' / 'b' / 'mappo-ocm' / 'seed0' / 'checkpoints' / 'latest.pt'
        while not ck.exists() and time.time() < deadline:
            time.sleep(0.2)
        assert ck.exists()
        kids = _children(proc.pid)
        assert kids
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out
    assert 'interrupted' in out
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids)  # every child is gone
    assert not (tmp_path / 'runs' / 'b' / 'mappo-ocm' / 'seed0' / 'DONE').exists()
    env['FAKE_EPISODE_SLEEP'] = '0'
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    starts = [c for c in _calls(tmp_path) if c.startswith('b/mappo-ocm/seed0')]
    assert len(starts) == 2 and starts[1] != 'b/mappo-ocm/seed0 start=0'


@pytest.mark.timeout(120)
def test_a_second_ctrl_c_kills_jobs_that_are_slow_to_stop_without_a_traceback(tmp_path):
    """The first SIGINT asks the jobs to checkpoint and stop (up to STOP_GRACE_S); a second
    one, while they have not, kills them at once: exit 130, no traceback, no child left."""
    env = dict(os.environ, FAKE_EPISODE_SLEEP='0.05', FAKE_IGNORE_TERM='1',
               PYTHONPATH=os.pathsep.join(sys.path))
    cmd = [sys.executable, '-m', 'ocm_experiment', '--results', str(tmp_path),
           '--tasks', 'b', '--seeds', '1', '--episodes', '2000', '--backend', BACKEND,
           '--no-plots']
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    lines = []
    try:
        ck = tmp_path / 'runs' / 'b' / 'mappo-ocm' / 'seed0' / 'checkpoints' / 'latest.pt'
        deadline = time.time() + 60
        while not ck.exists() and time.time() < deadline:
            time.sleep(0.2)
        assert ck.exists()
        kids = _children(proc.pid)
        assert kids
        proc.send_signal(signal.SIGINT)
        for line in proc.stdout:  # the runner says it is stopping before it waits
            lines.append(line)
            if 'interrupted' in line:
                break
        assert all(_alive(k) for k in kids)  # they ignore SIGTERM: still running
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)  # well before STOP_GRACE_S
    finally:
        if proc.poll() is None:
            proc.kill()
    out = ''.join(lines) + out
    assert proc.returncode == 130, out
    assert 'interrupted again: killing' in out and 'Traceback' not in out, out
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids)
    assert runner.STOP_GRACE_S > 30
