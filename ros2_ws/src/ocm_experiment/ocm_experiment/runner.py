"""Run the grid on a core budget: one training per core, resumable, Ctrl-C safe.

Every job (a training run, its evaluation, or the random/optimal reference returns of a
(task, reward)) runs in its own child process (forked, fresh per job) with one torch thread.
The scheduler keeps the sum of the running jobs' core costs within the budget
(``min(2, os.cpu_count())`` by default); an A3C run costs its number of worker processes
(capped at the budget, so it then runs alone). Children ignore SIGINT: on Ctrl-C the parent
sends each running child SIGTERM, which the child turns into ``KeyboardInterrupt`` so the
learner can stop cleanly; an interrupted run resumes from ``checkpoints/latest.pt`` on the
next invocation. A run is *complete* when its run folder has ``DONE`` and its evaluation
file exists; complete runs are skipped. Each run folder holds the ``spec.json`` of the
run it was made for (episodes, config overrides such as ``--eval-every`` or the peers'
``n_steps``): a grid that asks for the same run id with other settings is refused
(:class:`SpecMismatchError`) instead of skipping or resuming a run trained otherwise.

The training, evaluation and reference computations come from a *backend* module (default
:mod:`ocm_experiment.backend`) with the functions ``train(spec, run_dir, progress)``,
``evaluate(spec, run_dir, episodes, seed) -> dict`` (``train`` may take a ``should_stop``
callable: then SIGTERM asks it to checkpoint and stop instead of raising),
``reference_returns(task, reward, episodes, seed) -> dict`` and ``cores(spec) -> int``.
Tests pass a fake backend by module name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import errno
import importlib
import inspect
import json
import multiprocessing as mp
from multiprocessing.connection import wait as mp_wait
import os
from pathlib import Path
import signal
import stat
import sys
import time
import traceback

from .grid import RunSpec
from .metrics import EVAL_EPISODES, EVAL_SEED, RANDOM_EPISODES

DEFAULT_BACKEND = 'ocm_experiment.backend'
"""Backend module used by the ``experiment`` command."""

START_METHOD = 'fork'
"""Start method of the job processes. 'fork' is cheap and the parent is single-threaded and
has not run torch when it forks (it only imports torch for the report, after the grid)."""

STOP_GRACE_S = 60.0
"""Seconds a child gets to stop after SIGTERM before it is killed."""


def core_budget(workers: int | None = None) -> int:
    """Cores the experiment may use: ``workers`` or ``min(2, os.cpu_count())``."""
    n = os.cpu_count() or 1
    return max(1, min(n, workers)) if workers else max(1, min(2, n))


def run_dir_of(results: Path, spec: RunSpec) -> Path:
    """Run folder of ``spec`` under the results folder."""
    return Path(results) / 'runs' / spec.run_id


def eval_path_of(results: Path, spec: RunSpec) -> Path:
    """Evaluation JSON of ``spec`` under the results folder."""
    return Path(results) / 'evals' / f'{spec.run_id}.json'


def reference_path_of(results: Path, task: str, reward: str) -> Path:
    """Random/optimal reference returns JSON of (task, reward)."""
    return Path(results) / 'references' / f'{Path(task).stem}-{reward}.json'


def log_path_of(results: Path, name: str) -> Path:
    """Child log file of a job."""
    return Path(results) / 'logs' / f'{name.replace("/", "__")}.log'


SPEC_FILE = 'spec.json'
"""File of a run folder that records the `RunSpec` it was made for."""

MAX_SPEC_BYTES = 65_536
"""Largest ``spec.json`` read; a larger one is refused unread."""


class SpecMismatchError(ValueError):
    """Run folders of the results folder were made for other settings than the grid's."""


def spec_record(spec: RunSpec) -> dict:
    """The settings of a run as JSON-ready data (what ``spec.json`` holds)."""
    return json.loads(json.dumps({
        'task': spec.task, 'algo': spec.algo, 'reward': spec.reward, 'seed': spec.seed,
        'episodes': spec.episodes, 'variant': spec.variant,
        'overrides': dict(spec.overrides)}))


def spec_conflict(results: Path, spec: RunSpec) -> str | None:
    """Why the run folder of ``spec`` belongs to other settings, or None (no folder, no
    ``spec.json`` (written before it existed) or the same settings)."""
    path = run_dir_of(results, spec) / SPEC_FILE
    not_ours = f'{spec.run_id}: {SPEC_FILE} is not a small regular file'
    try:
        # No link followed, and the checks are on the file that is then read.
        fd = os.open(path, os.O_RDONLY | getattr(os, 'O_NOFOLLOW', 0) | os.O_NONBLOCK)
    except FileNotFoundError:
        return None
    except OSError as exc:
        return not_ours if exc.errno == errno.ELOOP else (
            f'{spec.run_id}: unreadable {SPEC_FILE} ({exc.__class__.__name__})')
    try:
        info = os.fstat(fd)
        # A spec is a few hundred bytes; a device or a huge file is no spec of ours.
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_SPEC_BYTES:
            return not_ours
        data = os.read(fd, MAX_SPEC_BYTES + 1)
    except OSError as exc:
        return f'{spec.run_id}: unreadable {SPEC_FILE} ({exc.__class__.__name__})'
    finally:
        os.close(fd)
    try:
        saved = json.loads(data.decode('utf-8'))
    except ValueError as exc:
        return f'{spec.run_id}: unreadable {SPEC_FILE} ({exc.__class__.__name__})'
    wanted = spec_record(spec)
    if not isinstance(saved, dict):
        return f'{spec.run_id}: {SPEC_FILE} is not a JSON object'
    differ = [f'{k} {saved.get(k)!r} there, {wanted[k]!r} asked' for k in wanted
              if saved.get(k) != wanted[k]]
    return f'{spec.run_id}: ' + '; '.join(differ) if differ else None


def check_specs(results: Path, specs: list[RunSpec]) -> None:
    """SpecMismatchError listing every run folder of ``specs`` made for other settings."""
    conflicts = [c for c in (spec_conflict(results, s) for s in specs) if c]
    if conflicts:
        shown = conflicts[:10] + ([f'... and {len(conflicts) - 10} more']
                                  if len(conflicts) > 10 else [])
        raise SpecMismatchError(
            f'{len(conflicts)} run folder(s) under {results} were made with other settings '
            '(use another --results folder, or delete those runs):\n  ' + '\n  '.join(shown))


def write_spec(results: Path, spec: RunSpec) -> None:
    """Record the settings of ``spec`` in its run folder (created if needed)."""
    write_json_atomic(run_dir_of(results, spec) / SPEC_FILE, spec_record(spec))


def is_trained(results: Path, spec: RunSpec) -> bool:
    """True if the run folder has DONE."""
    return (run_dir_of(results, spec) / 'DONE').exists()


def is_complete(results: Path, spec: RunSpec) -> bool:
    """True if the run trained (DONE) and was evaluated."""
    return is_trained(results, spec) and eval_path_of(results, spec).exists()


def write_json_atomic(path: Path, data) -> None:
    """Write JSON via a temporary file and rename (readers never see a partial file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True))
    os.replace(tmp, path)


@dataclass
class Job:
    """A unit of work for a child process."""

    name: str
    """Human-readable id (run id or 'ref/<task>-<reward>')."""
    kind: str
    """'run' or 'reference'."""
    cost: int
    """Cores it occupies."""
    spec: RunSpec | None = None
    """The run (kind 'run')."""
    task: str = ''
    """Task (kind 'reference')."""
    reward: str = ''
    """Reward (kind 'reference')."""


@dataclass
class RunnerSummary:
    """What a grid invocation did."""

    skipped: list[str] = field(default_factory=list)
    """Jobs already complete before this invocation."""
    finished: list[str] = field(default_factory=list)
    """Jobs completed by this invocation."""
    failed: dict[str, str] = field(default_factory=dict)
    """Job name -> reason (exit code; see the job's log)."""
    interrupted: bool = False
    """True if stopped by Ctrl-C / SIGTERM."""


def _set_threads() -> None:
    """One intra-op thread per process (the core budget counts processes).

    Sets the OpenMP/BLAS variables for anything imported later and, if torch is already
    imported, ``torch.set_num_threads(1)``; the backend sets torch's threads itself (not
    importing torch here keeps jobs that do not need it cheap).
    """
    for var in ('OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'OPENBLAS_NUM_THREADS'):
        os.environ[var] = '1'
    if 'torch' in sys.modules:
        sys.modules['torch'].set_num_threads(1)


def _child_main(backend_name: str, job: Job, results: str, log_file: str, progress: bool,
                eval_episodes: int, random_episodes: int) -> None:
    """Entry point of a child process: run one job, exit 0 on success, 3 if interrupted."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = {'requested': False, 'graceful': False}

    def _term(signum, frame):
        # Our learners poll should_stop() and checkpoint at the next update boundary; any
        # other job is interrupted right away (its files are written atomically).
        first = not stop['requested']
        stop['requested'] = True
        if not (first and stop['graceful']):
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    Path(log_file).parent.mkdir(parents=True, exist_ok=True)
    log = open(log_file, 'a', buffering=1)
    sys.stdout = sys.stderr = log
    os.dup2(log.fileno(), 1)
    os.dup2(log.fileno(), 2)
    results_p = Path(results)
    try:
        _set_threads()
        backend = importlib.import_module(backend_name)
        if job.kind == 'reference':
            ref = backend.reference_returns(job.task, job.reward, random_episodes, EVAL_SEED)
            write_json_atomic(reference_path_of(results_p, job.task, job.reward), ref)
        else:
            spec = job.spec
            run_dir = run_dir_of(results_p, spec)
            if not (run_dir / 'DONE').exists():
                print(f'[{time.strftime("%H:%M:%S")}] train {spec.run_id}', flush=True)
                if 'should_stop' in inspect.signature(backend.train).parameters:
                    stop['graceful'] = True
                    backend.train(spec, run_dir, progress,
                                  should_stop=lambda: stop['requested'])
                    stop['graceful'] = False
                else:
                    backend.train(spec, run_dir, progress)
            if not (run_dir / 'DONE').exists():
                raise RuntimeError(f'training of {spec.run_id} returned without DONE')
            print(f'[{time.strftime("%H:%M:%S")}] evaluate {spec.run_id}', flush=True)
            res = backend.evaluate(spec, run_dir, eval_episodes, EVAL_SEED)
            res.update(episodes=eval_episodes, seed=EVAL_SEED)
            write_json_atomic(eval_path_of(results_p, spec), res)
    except KeyboardInterrupt:
        print('interrupted', flush=True)
        log.flush()
        os._exit(3)
    except BaseException:
        traceback.print_exc()
        log.flush()
        os._exit(1)
    log.flush()


def plan_jobs(specs: list[RunSpec], results: Path, budget: int, backend,
              random_episodes: int = RANDOM_EPISODES) -> tuple[list[Job], list[str]]:
    """Pending jobs (references first, then runs in grid order) and skipped job names."""
    jobs: list[Job] = []
    skipped: list[str] = []
    refs = []
    for s in specs:
        if (s.task, s.reward) not in refs:
            refs.append((s.task, s.reward))
    for task, reward in refs:
        name = f'ref/{Path(task).stem}-{reward}'
        if reference_path_of(results, task, reward).exists():
            skipped.append(name)
        else:
            jobs.append(Job(name, 'reference', 1, task=task, reward=reward))
    for s in specs:
        if is_complete(results, s):
            skipped.append(s.run_id)
            continue
        cost = max(1, min(budget, int(backend.cores(s))))
        jobs.append(Job(s.run_id, 'run', cost, spec=s))
    return jobs, skipped


def run_grid(specs: list[RunSpec], results: Path, workers: int | None = None,
             backend: str = DEFAULT_BACKEND, progress: bool = True,
             eval_episodes: int = EVAL_EPISODES, random_episodes: int = RANDOM_EPISODES,
             log=print) -> RunnerSummary:
    """Run every incomplete job of ``specs`` within the core budget; see the module doc."""
    results = Path(results)
    results.mkdir(parents=True, exist_ok=True)
    budget = core_budget(workers)
    backend_mod = importlib.import_module(backend)
    check_specs(results, specs)
    pending, skipped = plan_jobs(specs, results, budget, backend_mod, random_episodes)
    for job in pending:
        # A run folder from before spec.json keeps no record: its settings are unknown,
        # so it is not stamped with this grid's.
        if job.spec is not None and not run_dir_of(results, job.spec).exists():
            write_spec(results, job.spec)
    summary = RunnerSummary(skipped=skipped)
    total = len(pending)
    if skipped:
        log(f'skipping {len(skipped)} complete job(s)')
    if not pending:
        return summary
    log(f'{total} job(s) to run on {budget} core(s)')
    ctx = mp.get_context(START_METHOD if START_METHOD in mp.get_all_start_methods() else None)
    running: dict[int, tuple[mp.process.BaseProcess, Job, float]] = {}
    t0 = time.time()

    def free() -> int:
        return budget - sum(j.cost for _, j, _ in running.values())

    old_term = signal.getsignal(signal.SIGTERM)
    old_int = signal.getsignal(signal.SIGINT)

    def _term(signum, frame):
        raise KeyboardInterrupt

    in_main = _is_main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, _term)
        # A shell that starts us in the background hands down SIGINT ignored; Ctrl-C
        # (and a supervisor's SIGINT) must still stop the grid cleanly.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        while pending or running:
            started = True
            while started and pending:
                started = False
                for i, job in enumerate(pending):
                    # References must finish before the runs' metrics need them, but runs do
                    # not depend on them to train, so any job that fits may start.
                    if job.cost <= free():
                        pending.pop(i)
                        p = ctx.Process(
                            target=_child_main, name=job.name,
                            args=(backend, job, str(results), str(log_path_of(results, job.name)),
                                  False, eval_episodes, random_episodes))
                        p.start()
                        running[p.sentinel] = (p, job, time.time())
                        log(f'start {job.name} (cores {job.cost}, pid {p.pid})')
                        started = True
                        break
            ready = mp_wait(list(running), timeout=5.0)
            for sentinel in ready:
                p, job, ts = running.pop(sentinel)
                p.join()
                done = len(summary.finished) + len(summary.failed) + 1
                if p.exitcode == 0:
                    summary.finished.append(job.name)
                    status = 'done'
                else:
                    summary.failed[job.name] = (
                        f'exit code {p.exitcode}; see {log_path_of(results, job.name)}')
                    status = f'FAILED (exit {p.exitcode})'
                log(f'[{done}/{total}] {status} {job.name} in {time.time() - ts:.0f} s '
                    f'(elapsed {time.time() - t0:.0f} s)')
    except KeyboardInterrupt:
        summary.interrupted = True
        procs = [p for p, _, _ in running.values()]
        try:
            log(f'interrupted: stopping {len(running)} running job(s) '
                '(they resume from their checkpoints on the next invocation)')
            _stop_children(procs, log)
        except KeyboardInterrupt:
            # A second Ctrl-C (or SIGTERM) while the jobs checkpoint: do not wait for them.
            if in_main:
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                signal.signal(signal.SIGTERM, signal.SIG_IGN)
            log(f'interrupted again: killing {sum(p.is_alive() for p in procs)} job(s) now '
                '(they resume from their last checkpoint)')
            _kill_children(procs)
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)
    return summary


def _is_main_thread() -> bool:
    """True in the main thread (signal handlers can only be set there)."""
    import threading
    return threading.current_thread() is threading.main_thread()


def _stop_children(procs, log) -> None:
    """SIGTERM each of our children by pid, wait, then kill the ones still alive."""
    for p in procs:
        if p.is_alive():
            try:
                os.kill(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.time() + STOP_GRACE_S
    for p in procs:
        p.join(max(0.0, deadline - time.time()))
        if p.is_alive():
            log(f'killing {p.name} (pid {p.pid})')
            _kill_children([p])


def _kill_children(procs) -> None:
    """SIGKILL each of our children still alive and reap it."""
    for p in procs:
        if p.is_alive():
            p.kill()
    for p in procs:
        p.join(5.0)
