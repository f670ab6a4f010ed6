"""Command line: errors (exit 2, no traceback), train + evaluate, Ctrl-C."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from ocm_learner.cli import main

_SRC = Path(__file__).resolve().parents[2] / 'ros2_ws' / 'src'
#: The learner and the model below it, from the source tree (no sourced workspace).
SRC = os.pathsep.join(str(_SRC / p) for p in ('ocm_learner', 'ocm_core'))


@pytest.mark.parametrize('argv,message', [
    (['train', '--task', 'no_such_task', '--algo', 'mappo'], 'no_such_task'),
    (['train', '--task', 'a', '--algo', 'dqn'], "unknown algo 'dqn'"),
    (['train', '--task', 'a', '--algo', 'ppo', '--reward', 'sparse'], 'unknown reward'),
    (['train', '--task', 'a', '--algo', 'ppo', '--set', 'bogus_key=1'], "'bogus_key'"),
    (['train', '--task', 'a', '--algo', 'ppo', '--set', 'clip_coef'], 'key=value'),
    (['train', '--task', 'a', '--algo', 'ppo', '--set', 'num_envs=two'], 'num_envs'),
    (['train', '--task', 'a', '--algo', 'ppo', '--set', 'advantage=td'], 'advantage'),
    (['evaluate', '--checkpoint', '/nonexistent/run'], 'no checkpoint'),
    (['train', '--algo', 'ppo'], '--task'),
    # Out of range: these failed deep inside training (num_steps=0: a reshape traceback,
    # num_envs=0, learning_rate=-1: tracebacks) or trained on nonsense (gamma=2, [0]).
    (['train', '--task', 'b', '--algo', 'mappo', '--set', 'num_steps=0'], "'num_steps'"),
    (['train', '--task', 'b', '--algo', 'mappo', '--set', 'num_envs=0'], "'num_envs'"),
    (['train', '--task', 'b', '--set', 'learning_rate=-1'], "'learning_rate'"),
    (['train', '--task', 'b', '--algo', 'mappo', '--set', 'gamma=2'], "'gamma'"),
    (['train', '--task', 'b', '--algo', 'ppo', '--set', 'hidden_sizes=[0]'], 'hidden_sizes'),
    (['train', '--task', 'b', '--algo', 'ppo', '--set', 'num_minibatches=1000'],
     'num_minibatches'),
    (['train', '--task', 'b', '--set', 'gamma=0.9', '--set', 'gamma=0.8'], 'given twice'),
])
def test_errors_exit_2_without_traceback(argv, message, capsys, tmp_path):
    assert main(argv + (['--run-dir', str(tmp_path)] if argv[0] == 'train' else [])) == 2
    err = capsys.readouterr().err
    assert message in err
    assert 'Traceback' not in err


def test_train_then_evaluate(tmp_path, capsys):
    run = tmp_path / 'run'
    code = main(['train', '--task', 'a', '--algo', 'mappo', '--reward', 'linear', '--seed', '1',
                 '--episodes', '8', '--run-dir', str(run), '--quiet',
                 '--set', 'num_steps=20', '--set', 'advantage=gae'])
    assert code == 0
    for name in ('config.yaml', 'metrics.csv', 'updates.csv', 'checkpoints/latest.pt',
                 'checkpoints/final.pt', 'learning_curve.png', 'tb', 'DONE'):
        assert (run / name).exists(), name
    assert 'advantage: gae' in (run / 'config.yaml').read_text()
    assert list((run / 'tb').glob('events.out.tfevents.*'))
    capsys.readouterr()
    assert main(['evaluate', '--checkpoint', str(run), '--episodes', '4', '--seed', '3']) == 0
    out = capsys.readouterr().out
    assert 'success rate:' in out and 'mean reward:' in out and 'mean steps:' in out


def test_config_lists_documented_fields(capsys):
    assert main(['config', '--algo', 'mappo']) == 0
    out = capsys.readouterr().out
    assert 'update_epochs = 4' in out and 'critic_epochs' in out and 'gae_lambda' in out
    assert 'gamma = 0.99  [0 <= gamma <= 1]' in out  # the accepted range, as refused


def _processes_mentioning(text):
    """pids whose command line contains `text` (forked workers share the parent's)."""
    out = subprocess.run(['pgrep', '-f', text], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


@pytest.mark.parametrize('algo', ['ppo', 'a3c'])
def test_ctrl_c_writes_checkpoint_and_exits_cleanly(tmp_path, algo):
    run = tmp_path / f'run_{algo}'
    env = dict(os.environ, PYTHONPATH=SRC, PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'ocm_learner.cli', 'train', '--task', 'a', '--algo', algo,
         '--episodes', '100000', '--run-dir', str(run), '--quiet'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        metrics = run / 'metrics.csv'
        while time.monotonic() < deadline:
            if metrics.exists() and len(metrics.read_text().splitlines()) > 5:
                break
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert 'checkpoint written to' in err and 'Traceback' not in err
    assert (run / 'checkpoints' / 'latest.pt').exists()
    assert not (run / 'DONE').exists()
    assert _processes_mentioning(str(run)) == []  # no worker left behind


def test_a_reader_that_closes_the_pipe_early_gets_no_traceback():
    """``./ocm config | head -1`` printed a BrokenPipeError traceback. The reader here is
    gone before the command writes (Python's start alone outlasts the close)."""
    src = os.pathsep.join(str(_SRC / p) for p in ('ocm_bringup', 'ocm_learner', 'ocm_core'))
    env = dict(os.environ, PYTHONPATH=src)
    proc = subprocess.Popen([sys.executable, '-m', 'ocm_bringup.cli', 'config', '--algo',
                             'ocppo'], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env)
    proc.stdout.close()
    code = proc.wait(60)
    err = proc.stderr.read().decode()
    assert code == 141, (code, err)
    assert 'Traceback' not in err and 'Broken pipe' not in err, err


def test_a_broken_pipe_that_is_not_stdout_is_still_an_error(monkeypatch):
    """Only a closed stdout ends quietly with 141; a worker's broken pipe is a failure."""
    from ocm_bringup import cli

    def broken() -> int:
        raise BrokenPipeError('a worker pipe')

    monkeypatch.setattr(cli, 'main', broken)
    with pytest.raises(BrokenPipeError):
        cli.console_main()


def test_the_second_ctrl_c_stays_a_stop_when_it_lands_in_a_class_body():
    """CI: the learner's second signal landed in a lazy import (fsspec's FSMap class
    body), where Python 3.11 wraps it in RuntimeError ("Error calling __set_name__"), and
    the node exited 1 as if the graph had failed. It is still the stop at once."""
    import signal as signals

    from ocm_learner.train import _StopFlag

    with pytest.raises(KeyboardInterrupt):
        with _StopFlag(handle_signals=False) as flag:
            flag._handler(signals.SIGINT, None)  # the first: a stop request
            assert flag.requested

            class Interrupting:
                def __set_name__(self, owner, name):
                    flag._handler(signals.SIGINT, None)  # the second, mid class body

            class _Lazy:  # noqa: B903 - the class body is the point
                attribute = Interrupting()
