"""The default learner (issue 12): object tokens, a permutation-equivariant joint actor,
masks that are the rules, learning task b, and the paper configuration left as it was."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from ocm_core import markov, tokens
from ocm_core.task import load_task
from ocm_learner.algos.config import DEFAULT_ALGO, make_config, MAPPOConfig, OCPPOConfig
from ocm_learner.algos.object_centric import (
    env_to_joint,
    joint_mask,
    joint_to_env,
    JointActor,
    TokenCritic,
)
from ocm_learner.envs import BatchedAbstractEnv, make_env
from ocm_learner.policy import Policy
from ocm_learner.train import evaluate_checkpoint, load_policy, resolve_config, run_training


def random_states(task, n_envs=16, steps=12, seed=0):
    """(obs, masks, env) snapshots of a batched token env under random masked actions."""
    env = BatchedAbstractEnv(task, n_envs, observation='tokens')
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        mask = info['action_mask']
        out.append((obs.copy(), mask.copy(), env.pos.copy(), env.held.copy(),
                    env.closed.copy()))
        actions = np.array([np.argwhere(m)[rng.integers(m.sum())] for m in mask])
        obs, _, _, _, info = env.step(actions)
    return out, env


def permute_objects(obs, n, perm):
    """The flat token observation with its object tokens reordered by `perm`."""
    tok, glob = tokens.split_tokens(obs, n)
    return torch.cat([tok[:, perm].reshape(len(obs), -1), glob], dim=-1)


@pytest.mark.parametrize('encoder', ['deepsets', 'attention'])
def test_shuffling_objects_shuffles_the_object_logits(encoder):
    torch.manual_seed(0)
    task = load_task('c')
    n = task.n_objects
    states, _ = random_states(task)
    obs = torch.as_tensor(np.concatenate([s[0] for s in states]))
    actor = JointActor(n, 32, encoder == 'attention')
    critic = TokenCritic(32, encoder == 'attention')
    perm = torch.as_tensor(np.random.default_rng(1).permutation(n))
    with torch.no_grad():
        base = actor.logits(obs)
        shuffled = actor.logits(permute_objects(obs, n, perm))
        v, v_shuffled = critic(obs), critic(permute_objects(obs, n, perm))
    torch.testing.assert_close(shuffled[:, 0], base[:, 0], rtol=1e-5, atol=1e-5)  # arm_init
    per_skill = base[:, 1:].reshape(-1, 3, n)
    per_skill_shuffled = shuffled[:, 1:].reshape(-1, 3, n)
    torch.testing.assert_close(per_skill_shuffled, per_skill[:, :, perm], rtol=1e-5,
                               atol=1e-5)
    torch.testing.assert_close(v_shuffled, v, rtol=1e-5, atol=1e-5)
    # The logits differ between objects at all (the test can fail).
    assert per_skill.std(-1).max() > 1e-6


def shift_the_cell_frame(obs, n, offset, ee_quaternion=(0.0, 1.0, 0.0, 0.0)):
    """The flat token observation with every object and the EE moved by `offset` and the
    EE turned: what changes when the whole scene is built elsewhere in the cell."""
    tok, glob = tokens.split_tokens(obs.clone(), n)
    tok[..., tokens.TOKEN_COLUMNS['position']] += torch.as_tensor(offset)
    glob[..., tokens.GLOBAL_COLUMNS['ee_position']] += torch.as_tensor(offset)
    glob[..., tokens.GLOBAL_COLUMNS['ee_quaternion']] = torch.as_tensor(ee_quaternion)
    return torch.cat([tok.reshape(len(obs), -1), glob], dim=-1)


@pytest.mark.parametrize('absolute_positions', [False, True])
def test_the_default_actor_decides_the_same_in_a_shifted_scene(absolute_positions):
    """Without the cell-frame columns the logits depend only on where things are relative
    to the target: moving the whole scene leaves them unchanged. The actor that sees
    those columns (the earlier default, and checkpoints from before) changes them."""
    torch.manual_seed(0)
    task = load_task('d')
    n = task.n_objects
    states, _ = random_states(task)
    obs = torch.as_tensor(np.concatenate([s[0] for s in states]))
    actor = JointActor(n, 32, absolute_positions=absolute_positions)
    with torch.no_grad():
        base = actor.logits(obs)
        shifted = actor.logits(shift_the_cell_frame(obs, n, (0.12, -0.2, 0.05)))
    if absolute_positions:
        assert (shifted - base).abs().max() > 1e-3
    else:
        torch.testing.assert_close(shifted, base, rtol=0, atol=0)


def test_ocppo_actor_leaves_out_the_cell_frame_and_its_critic_keeps_it():
    from ocm_learner.algos.ocppo import ObjectCentricPPO

    cfg = OCPPOConfig()
    assert cfg.actor_absolute_positions is False
    learner = ObjectCentricPPO(4, cfg)
    assert not learner.actor.encoder.absolute_positions
    assert learner.critic.encoder.absolute_positions
    assert learner.actor.encoder.token_columns.tolist() == [
        i for i in range(tokens.TOKEN_DIM)
        if i not in range(*tokens.TOKEN_COLUMNS['position'].indices(tokens.TOKEN_DIM))]
    seeing = ObjectCentricPPO(4, dataclasses.replace(cfg, actor_absolute_positions=True))
    assert seeing.actor.encoder.token_columns.tolist() == list(range(tokens.TOKEN_DIM))


def test_an_actor_saved_before_the_field_existed_still_loads():
    """Checkpoint configs without `actor_absolute_positions` hold an actor that saw the
    cell frame: make_actor builds that shape, so its weights load."""
    from ocm_learner.algos.ocppo import make_actor

    torch.manual_seed(0)
    old = JointActor(4, 16, False, 'relu', absolute_positions=True)
    config = {'hidden_size': 16, 'encoder': 'deepsets', 'activation': 'relu'}
    loaded = make_actor(4, config)
    loaded.load_state_dict(old.state_dict())
    new = make_actor(4, {**config, 'actor_absolute_positions': False})
    with pytest.raises(RuntimeError):
        new.load_state_dict(old.state_dict())


def test_one_network_serves_any_number_of_objects():
    """The same weights act on 3 objects (task a) and on 8 (task c)."""
    torch.manual_seed(0)
    actor = JointActor(3, 32)
    for name in ('a', 'c'):
        task = load_task(name)
        obs, info = make_env(name, observation='tokens').reset(seed=0)
        logits = actor.logits(torch.as_tensor(obs)[None])
        assert logits.shape == (1, 1 + 3 * task.n_objects)


def test_joint_index_round_trip():
    n = 5
    j = np.arange(1 + 3 * n)
    skill, obj = joint_to_env(j, n).T
    assert skill[0] == markov.ARM_INIT and obj[0] == 0
    assert np.array_equal(env_to_joint(skill, obj, n), j)
    assert set(map(tuple, joint_to_env(j[1:], n).tolist())) == {
        (k, o) for k in (1, 2, 3) for o in range(n)}


@pytest.mark.parametrize('task', ['b', 'c', 'd'])
def test_masks_exclude_every_action_the_abstract_model_refuses(task):
    """Every joint action the mask allows is SUCCESS in the abstract model; every
    (skill, object) it refuses is masked; arm_init is one action."""
    task = load_task(task)
    n = task.n_objects
    states, env = random_states(task, steps=15, seed=3)
    torch.manual_seed(0)
    actor = JointActor(n, 16)
    refused_seen = 0
    for obs, mask, pos, held, closed in states:
        jm = joint_mask(torch.as_tensor(mask)).numpy()
        table = markov.precondition_table(pos, task.sizes, task.hole_sides, held, closed)
        for b in range(len(obs)):
            for j in range(1 + 3 * n):
                k, o = joint_to_env(j, n)
                outcome = markov.transition_outcomes(table[b:b + 1], task.hole_sides,
                                                     np.array([k]), np.array([o]))[0]
                if outcome != markov.Outcome.SUCCESS:
                    refused_seen += 1
                    assert not jm[b, j], (j, markov.Outcome(outcome).name)
                else:
                    assert jm[b, j]
        # Sampling from the masked actor only ever gives allowed actions.
        with torch.no_grad():
            actions, _ = actor.act(torch.as_tensor(obs), torch.as_tensor(mask))
        env_actions = actor.env_actions(actions)
        outcomes = markov.transition_outcomes(table, task.hole_sides, env_actions[:, 0],
                                              env_actions[:, 1])
        assert np.all(outcomes == markov.Outcome.SUCCESS)
    assert refused_seen > 0


def test_tokens_say_type_held_in_place_and_residual():
    """Task b after pick(yellow) then place(red): the tokens say it."""
    task = load_task('b')
    env = make_env('b', observation='tokens')
    obs, _ = env.reset(seed=0)
    n = task.n_objects
    red, yellow = task.object_ids.index('red_cube'), task.object_ids.index('yellow_cube')
    c = tokens.TOKEN_COLUMNS
    tok, _ = tokens.split_tokens(obs, n)
    assert np.all(tok[:, c['type']] == [1, 0, 0])
    assert tok[yellow, c['in_place']][0] == 0 and np.abs(tok[yellow, c['residual']]).max() > 0
    obs, *_ = env.step(np.array([markov.PICK, yellow]))
    tok, glob = tokens.split_tokens(obs, n)
    assert tok[yellow, c['held']][0] == 1 and glob[tokens.GLOBAL_COLUMNS['held_has_target']]
    # Placing onto red puts yellow on top of red: red's offset to yellow's target is
    # (0, 0, -h/2 - h/2) = straight down by one block.
    np.testing.assert_allclose(tok[red, c['to_held_target']], [0, 0, -0.05], atol=1e-6)
    obs, _, term, _, info = env.step(np.array([markov.PLACE, red]))
    tok, _ = tokens.split_tokens(obs, n)
    assert info['success'] and term
    assert tok[yellow, c['in_place']][0] == 1
    np.testing.assert_allclose(tok[yellow, c['residual']], 0, atol=1e-6)


def test_default_algo_is_ocppo_and_mappo_is_the_paper_configuration():
    assert DEFAULT_ALGO == 'ocppo'
    assert isinstance(resolve_config('b', None, 'ocm'), OCPPOConfig)
    paper = make_config('mappo')
    assert paper == MAPPOConfig()
    assert (paper.advantage, paper.mask_actions, paper.num_steps, paper.num_envs) == (
        'paper_mc', False, 32, 4)
    for f in dataclasses.fields(OCPPOConfig):
        assert f.metadata.get('doc'), f.name


def test_default_learner_learns_task_b(tmp_path):
    """The usual "it learns" test: >= 90% greedy success on 100 seeded episodes within
    a small budget; the final checkpoint holds the best greedy weights."""
    run = run_training('b', None, 'ocm', 0, tmp_path / 'run', episodes=200, progress=False)
    evals = (run / 'evals.csv').read_text().splitlines()
    assert evals[0] == 'episode,global_step,greedy_success' and len(evals) > 2
    best = max(float(line.split(',')[2]) for line in evals[1:])
    result = evaluate_checkpoint(run / 'checkpoints' / 'final.pt', episodes=100)
    assert result.success_rate >= 0.9
    assert result.success_rate == pytest.approx(best)
    actor, ckpt = load_policy(run)
    policy = Policy.from_checkpoint(actor, ckpt)
    assert ckpt['algo'] == 'ocppo' and policy.observation == 'tokens'


def test_the_default_learner_keeps_what_it_learned(tmp_path):
    """Task b, seed 118 (this machine's curve): by episode 87 every training episode was
    the same 2-step success, the per-minibatch normalised advantages were noise, and the
    next update moved the policy far (approx_kl 0.96). Its greedy success fell from 1.0
    to 0.0 and stayed there: the last weights solved nothing, only the best checkpoint
    did. With target_kl the update stops early, and the last weights keep the task."""
    import csv

    run = run_training('b', None, 'ocm', 118, tmp_path / 'run', episodes=200,
                       overrides={'eval_interval': 20}, progress=False)
    with open(run / 'evals.csv', newline='') as fh:
        curve = [float(r['greedy_success']) for r in csv.DictReader(fh)]
    assert max(curve) >= 0.95
    assert min(curve[curve.index(max(curve)):]) >= 0.9, curve
    last = evaluate_checkpoint(run / 'checkpoints' / 'latest.pt', episodes=100)
    assert last.success_rate >= 0.95
    with open(run / 'updates.csv', newline='') as fh:
        kls = [float(r['approx_kl']) for r in csv.DictReader(fh)]
    assert max(kls) < 0.5, kls


def test_default_learner_resumes_on_the_same_curve(tmp_path):
    over = {'eval_interval': 10, 'eval_episodes': 20}
    whole = run_training('b', None, 'ocm', 1, tmp_path / 'a', episodes=40, overrides=over,
                         progress=False)
    calls = {'n': 0}

    def stop():
        calls['n'] += 1
        return calls['n'] > 3
    with pytest.raises(KeyboardInterrupt):
        run_training('b', None, 'ocm', 1, tmp_path / 'b', episodes=40, overrides=over,
                     progress=False, should_stop=stop)
    resumed = run_training('b', None, 'ocm', 1, tmp_path / 'b', episodes=40, overrides=over,
                           progress=False)

    def rows(path):
        return [r.rsplit(',', 1)[0] for r in (path / 'metrics.csv').read_text().splitlines()]
    assert rows(whole) == rows(resumed)
    assert (whole / 'evals.csv').read_text() == (resumed / 'evals.csv').read_text()


def test_paper_configuration_reproduces_its_fingerprint():
    """Same seed, same curve as before issue 12 (the recorded b/mappo fingerprint)."""
    from fingerprint.fingerprint import fingerprint_differences, REFERENCE, training_fingerprint

    ref = json.loads(REFERENCE.read_text())['trainings']['b/mappo']
    assert fingerprint_differences(training_fingerprint('b', 'mappo', ref['episodes']),
                                   ref) == []


def test_rollouts_hold_whole_episodes_unless_the_task_keeps_running_after_success():
    """Task a runs its 40 steps whatever happens (no termination on success): half-episode
    rollouts give it more updates per episode; tasks that end on success keep whole
    episodes (half-episode rollouts made d much worse, docs/learners.md)."""
    from ocm_learner.train import resolve_config

    assert resolve_config('a', None, 'ocm').num_steps == 20
    for task, steps in (('b', 20), ('c', 40), ('d', 40)):
        assert resolve_config(task, None, 'ocm').num_steps == steps
    assert resolve_config('a', None, 'ocm', overrides={'num_steps': 40}).num_steps == 40


def test_a_run_saved_before_the_new_fields_resumes_as_it_was_trained(tmp_path):
    """A checkpoint whose config predates `actor_absolute_positions` and `hindsight`
    resumes with the actor it holds (one that saw the cell frame) and without hindsight.
    It used to be read with today's defaults: the weights did not fit the smaller actor
    (size mismatch) and config.yaml already said otherwise."""
    import yaml

    from ocm_learner.algos.checkpoint import load_checkpoint, save_checkpoint

    old = {'actor_absolute_positions': True, 'hindsight': False, 'eval_interval': 10,
           'eval_episodes': 10}
    run = tmp_path / 'run'
    calls = {'n': 0}

    def stop():
        calls['n'] += 1
        return calls['n'] > 2
    with pytest.raises(KeyboardInterrupt):
        run_training('b', None, 'ocm', 0, run, episodes=30, overrides=old, progress=False,
                     should_stop=stop)
    latest = run / 'checkpoints' / 'latest.pt'
    state = load_checkpoint(latest)
    for key in ('actor_absolute_positions', 'hindsight'):
        del state['config'][key]      # as written before the fields existed
    save_checkpoint(latest, state)
    run_training('b', None, 'ocm', 0, run, episodes=30, progress=False)
    saved = yaml.safe_load((run / 'config.yaml').read_text())
    config = saved.get('config', saved)
    assert config['actor_absolute_positions'] is True and config['hindsight'] is False
    final = load_checkpoint(run / 'checkpoints' / 'final.pt')
    assert final['learner']['actor']['encoder.phi.0.weight'].shape[1] == (
        tokens.TOKEN_DIM + tokens.GLOBAL_DIM)
