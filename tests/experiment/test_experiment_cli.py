"""End to end: the experiment command on a tiny grid (fake backend), files and structure."""

import csv

import pytest

from ocm_experiment import experiment_main, report


@pytest.fixture(scope='module')
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp('exp')
    argv = ['--results', str(out), '--seeds', '3', '--episodes', '60', '--backend',
            'fake_backend', '--peers', '--improvements', '--only',
            'a/mappo-*,a/ppo-*,a/a3c-*,b/mappo-ocm,b/mappo-linear,b/mappo-ocm+mask,'
            'b/sb3_maskppo-ocm']
    assert experiment_main(argv) == 0
    return out, argv


def test_files_exist(results):
    out, _ = results
    for name in ('table.md', 'table.csv', 'runs.csv', 'verdicts.md', 'fig7_curves_a.png',
                 'fig6_curves_bcd.png', 'fig8_stats_a.png', 'curves_peers.png',
                 'curves_improvements.png'):
        assert (out / name).exists() and (out / name).stat().st_size > 0, name


def test_table_structure(results):
    out, _ = results
    md = (out / 'table.md').read_text()
    assert '## Paper setting (Table 1)' in md and '## Peers' in md and '## Our improvements' in md
    assert '| b | mappo | ocm | 60 | 3 |' in md and '| 494.8 |' in md and '88 ± 12.14' in md
    rows = list(csv.DictReader(open(out / 'table.csv')))
    methods = [r['method'] for r in rows]
    assert methods[:8] == ['a/mappo-ocm', 'a/mappo-linear', 'a/ppo-ocm', 'a/ppo-linear',
                           'a/a3c-ocm', 'a/a3c-linear', 'b/mappo-ocm', 'b/mappo-linear']
    assert 'b/mappo-ocm+mask' in methods and 'b/sb3_maskppo-ocm' in methods
    assert 'b/sb3_ppo-ocm' not in methods and 'a/sb3_ppo-ocm' not in methods
    r = rows[0]
    assert r['runs'] == '3' and float(r['paper_learning_time']) == 88.0
    assert float(r['success_rate_mean']) == pytest.approx(0.9)
    assert int(r['abs_learning_time_count']) == 3
    runs = list(csv.DictReader(open(out / 'runs.csv')))
    assert len(runs) == 3 * (6 + 4 + 2 + 1 + 1)


def test_verdicts(results):
    out, _ = results
    md = (out / 'verdicts.md').read_text()
    # the fake curves make OCM faster than linear and MAPPO < PPO < A3C
    for c in report.CLAIMS:
        if c.a.startswith(('a/', 'b/')):
            assert f'## {c.text}' in md
    assert '## OCM learns faster than linear on task c' not in md
    assert md.count('**Verdict: reproduces.**') >= 5
    assert 'Only 3 seed(s) per group' in md
    assert '34.22% is exactly Table 1' in md


def test_rerun_skips_everything(results, capsys):
    out, argv = results
    before = (out / 'calls.log').read_text()
    assert experiment_main(argv) == 0
    assert (out / 'calls.log').read_text() == before
    assert 'grid: 0 finished' in capsys.readouterr().out


def test_dry_run_and_empty_filter(results, capsys):
    out, _ = results
    assert experiment_main(['--results', str(out), '--tasks', 'a', '--seeds', '3',
                            '--episodes', '60', '--dry-run']) == 0
    text = capsys.readouterr().out
    assert 'a/mappo-ocm/seed0' in text and 'complete' in text and '18 run(s)' in text
    assert experiment_main(['--results', str(out), '--only', 'zzz', '--dry-run']) == 2


def test_extra_rows_in_verdicts(results):
    out, _ = results
    md = (out / 'verdicts.md').read_text()
    assert '## Our improvements against the paper setting' in md
    assert '| `b/mappo-ocm+mask` | `b/mappo-ocm` |' in md
    assert '## Peers against our MAPPO' in md and '| `b/sb3_maskppo-ocm` | `b/mappo-ocm` |' in md


def test_failed_runs_exit_1_and_report_only(tmp_path, monkeypatch, capsys):
    argv = ['--results', str(tmp_path), '--tasks', 'b', '--seeds', '2', '--episodes', '30',
            '--backend', 'fake_backend', '--no-plots']
    monkeypatch.setenv('FAKE_FAIL_AT', '12')
    assert experiment_main(argv) == 1
    assert 'FAILED b/mappo-ocm/seed0' in capsys.readouterr().err
    assert (tmp_path / 'table.md').exists()  # report of what finished (nothing yet)
    assert '| b | mappo |' not in (tmp_path / 'table.md').read_text()
    monkeypatch.delenv('FAKE_FAIL_AT')
    assert experiment_main(argv + ['--report-only']) == 0  # no training
    assert not (tmp_path / 'runs' / 'b' / 'mappo-ocm' / 'seed0' / 'DONE').exists()
    assert experiment_main(argv) == 0
    assert '| b | mappo | ocm | 30 | 2 |' in (tmp_path / 'table.md').read_text()


def test_a_rerun_with_other_settings_is_refused_not_mixed_in(tmp_path, capsys):
    """The run id says task, algo, reward and seed, not the budget or the overrides: a
    second grid into the same results folder with another --episodes or --eval-every
    used to skip the complete runs (or resume the interrupted ones) trained with the first
    settings and report them as the second's. Now it is refused with the runs and
    settings that differ, and nothing is trained or overwritten; the same settings
    still skip."""
    from ocm_experiment import runner

    base = ['--results', str(tmp_path), '--seeds', '1', '--backend', 'fake_backend',
            '--peers', '--only', 'b/sb3_maskppo-ocm', '--no-plots']
    assert experiment_main(base + ['--episodes', '40', '--eval-every', '5']) == 0
    run_dir = tmp_path / 'runs' / 'b' / 'sb3_maskppo-ocm' / 'seed0'
    saved = (run_dir / runner.SPEC_FILE).read_text()
    metrics = (run_dir / 'metrics.csv').read_bytes() if (run_dir / 'metrics.csv').exists() \
        else None
    capsys.readouterr()
    for other in (['--episodes', '60', '--eval-every', '5'],
                  ['--episodes', '40', '--eval-every', '10'],
                  ['--episodes', '40', '--eval-every', '5', '--peer-n-steps', '64']):
        assert experiment_main(base + other) == 2
        err = capsys.readouterr().err
        assert 'b/sb3_maskppo-ocm/seed0' in err and 'other settings' in err
        assert (run_dir / runner.SPEC_FILE).read_text() == saved
        if metrics is not None:
            assert (run_dir / 'metrics.csv').read_bytes() == metrics
    assert experiment_main(base + ['--episodes', '40', '--eval-every', '5', '--dry-run']) == 0
    assert 'complete' in capsys.readouterr().out
    assert experiment_main(base + ['--episodes', '40', '--eval-every', '10', '--dry-run']) == 0
    assert 'conflict' in capsys.readouterr().out
    assert experiment_main(base + ['--episodes', '40', '--eval-every', '5']) == 0
    assert 'skipping' in capsys.readouterr().out


def test_a_run_folder_with_a_bad_spec_file_is_refused(tmp_path, capsys):
    from ocm_experiment import runner

    base = ['--results', str(tmp_path), '--seeds', '1', '--backend', 'fake_backend',
            '--peers', '--only', 'b/sb3_maskppo-ocm', '--no-plots', '--episodes', '40']
    run_dir = tmp_path / 'runs' / 'b' / 'sb3_maskppo-ocm' / 'seed0'
    run_dir.mkdir(parents=True)
    spec = run_dir / runner.SPEC_FILE
    for text in ('{not json', '[1, 2]', 'x' * 100_000):
        spec.write_text(text)
        assert experiment_main(base) == 2
        assert 'b/sb3_maskppo-ocm/seed0' in capsys.readouterr().err
    # A link to an endless device: refused unread (reading it raised MemoryError).
    spec.unlink()
    spec.symlink_to('/dev/zero')
    assert experiment_main(base + ['--dry-run']) == 0
    assert 'conflict' in capsys.readouterr().out
    assert experiment_main(base) == 2
    assert 'not a small regular file' in capsys.readouterr().err


def test_a_report_of_runs_made_with_other_settings_is_refused(tmp_path, capsys):
    """--report-only labelled runs of 40 episodes with the 60 asked for."""
    base = ['--results', str(tmp_path), '--seeds', '1', '--backend', 'fake_backend',
            '--peers', '--only', 'b/sb3_maskppo-ocm', '--no-plots']
    assert experiment_main(base + ['--episodes', '40']) == 0
    capsys.readouterr()
    assert experiment_main(base + ['--episodes', '60', '--report-only']) == 2
    assert 'other settings' in capsys.readouterr().err
    assert experiment_main(base + ['--episodes', '40', '--report-only']) == 0


def test_a_run_folder_from_before_spec_files_is_not_stamped_with_new_settings(tmp_path):
    """A run folder without spec.json (made before the file existed) has unknown
    settings: resuming it must not write this grid's settings into it as if they were
    its own (they were written, and the next grid took them as the truth)."""
    import os

    from ocm_experiment import runner

    base = ['--results', str(tmp_path), '--seeds', '1', '--backend', 'fake_backend',
            '--peers', '--only', 'b/sb3_maskppo-ocm', '--no-plots']
    os.environ['FAKE_FAIL_AT'] = '20'
    try:
        assert experiment_main(base + ['--episodes', '40']) == 1
    finally:
        del os.environ['FAKE_FAIL_AT']
    run_dir = tmp_path / 'runs' / 'b' / 'sb3_maskppo-ocm' / 'seed0'
    (run_dir / runner.SPEC_FILE).unlink()  # as a folder of an older version
    assert experiment_main(base + ['--episodes', '60']) == 0
    assert not (run_dir / runner.SPEC_FILE).exists()


@pytest.mark.parametrize('kind', ['file', 'dangling link'])
def test_a_results_path_that_is_no_folder_is_refused_with_a_clear_error(tmp_path, capsys,
                                                                       kind):
    """Before: a traceback (FileExistsError) for a file, and, once the specs were checked
    first, a misleading 'made with other settings'."""
    target = tmp_path / 'results'
    if kind == 'file':
        target.write_text('not a folder')
    else:
        target.symlink_to(tmp_path / 'missing')
    argv = ['--results', str(target), '--seeds', '1', '--episodes', '4', '--backend',
            'fake_backend', '--peers', '--only', 'b/sb3_maskppo-ocm', '--no-plots']
    assert experiment_main(argv) == 2
    assert 'is not a folder' in capsys.readouterr().err
    assert experiment_main(argv + ['--report-only']) == 2
    assert target.is_symlink() or target.read_text() == 'not a folder'  # left as it was
