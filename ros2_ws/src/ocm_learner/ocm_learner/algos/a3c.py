"""A3C baseline (Mnih et al. 2016): asynchronous Hogwild workers with n-step returns.

`num_workers` processes (torch.multiprocessing) each own an environment and a local copy
of the network. Each worker repeatedly: copies the shared parameters, acts `num_steps`
steps, computes n-step returns (bootstrapped with V after n steps or at a time limit,
zero at termination), back-propagates the actor-critic loss locally, hands the gradients
to the *shared* parameters and steps the *shared* Adam (its moment buffers live in shared
memory too). No locks: updates race, as in Hogwild.

The main process only consumes the workers' messages (episodes, update statistics),
numbers episodes in completion order into metrics.csv, writes checkpoints and stops the
workers. Determinism: with several workers the interleaving of updates depends on the OS
scheduler, so two same-seed runs differ; with `num_workers=1` the run is reproducible
(the single worker is seeded and stops itself exactly at the budget).
"""

import queue as queue_mod
import signal
import time
import traceback

import numpy as np
import torch
from torch import multiprocessing as mp
from torch import nn

from ..policy import Policy
from .buffer import compute_advantages
from .networks import Critic, FlatActor, NUM_SKILLS
from .ppo import explained_variance


class ActorCritic(nn.Module):
    """Flat actor + critic (separate bodies) in one module, for one shared optimiser."""

    def __init__(self, obs_dim: int, n_objects: int, hidden=(64, 64), activation='tanh'):
        super().__init__()
        self.actor = FlatActor(obs_dim, NUM_SKILLS * n_objects, hidden, activation)
        self.critic = Critic(obs_dim, hidden, activation)


class SharedAdam(torch.optim.Adam):
    """Adam whose state (step, moments) is allocated up front in shared memory."""

    def __init__(self, params, lr=1e-3, betas=(0.9, 0.999), eps=1e-8):
        super().__init__(params, lr=lr, betas=betas, eps=eps)
        for group in self.param_groups:
            for p in group['params']:
                state = self.state[p]
                state['step'] = torch.zeros(())
                state['exp_avg'] = torch.zeros_like(p.data)
                state['exp_avg_sq'] = torch.zeros_like(p.data)
        self.share_memory()

    def share_memory(self) -> None:
        for group in self.param_groups:
            for p in group['params']:
                for value in self.state[p].values():
                    value.share_memory_()

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict)
        for group in self.param_groups:  # loaded tensors are fresh: share them again
            for p in group['params']:
                self.state[p]['step'] = self.state[p]['step'].float().reshape(())
        self.share_memory()


def _worker(rank, env_fn, model, optimizer, config, seed, counters, stop, messages):
    """One asynchronous actor-learner (runs in a child process)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is handled by the main process
    try:
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(seed)
        np.random.seed(seed % 2**32)
        env = env_fn()
        local = ActorCritic(model.obs_dim, model.n_objects, tuple(config.hidden_sizes),
                            config.activation)
        policy = Policy(local.actor, 'a3c', config.mask_actions)
        obs, info = env.reset(seed=seed)
        ep_reward, ep_length = 0.0, 0
        n = config.num_steps
        stats = []
        while not stop.is_set():
            local.load_state_dict(model.state_dict())
            obs_buf, act_buf, rew, term, trunc, final_v, mask_buf = [], [], [], [], [], [], []
            for _ in range(n):
                o = torch.as_tensor(np.asarray(obs), dtype=torch.float32)[None]
                mask = policy.mask(info)  # (1, 4 N) or None, as in training
                with torch.no_grad():
                    a, _ = local.actor.act(o, mask)
                obs, r, te, tr, info = env.step(policy.env_action(a))
                obs_buf.append(o[0])
                act_buf.append(a[0])
                mask_buf.append(None if mask is None else mask[0])
                rew.append(float(r))
                term.append(bool(te))
                trunc.append(bool(tr) and not te)
                final_v.append(0.0)
                ep_reward += float(r)
                ep_length += 1
                with counters['lock']:
                    counters['steps'].value += 1
                    step_now = counters['steps'].value
                if te or tr:
                    if trunc[-1]:
                        with torch.no_grad():
                            final_v[-1] = float(local.critic(
                                torch.as_tensor(np.asarray(obs), dtype=torch.float32)[None]))
                    with counters['lock']:
                        counters['episodes'].value += 1
                        ep_now = counters['episodes'].value
                    messages.put(('episode', rank, ep_reward, ep_length,
                                  bool(info.get('success', False)), step_now))
                    ep_reward, ep_length = 0.0, 0
                    obs, info = env.reset()
                    if _budget_hit(config, ep_now, step_now, counters):
                        stop.set()
                        break
            if not obs_buf:
                break
            # n-step returns = the MC returns of the segment with the bootstraps.
            o_last = torch.as_tensor(np.asarray(obs), dtype=torch.float32)[None]
            obs_t = torch.stack(obs_buf)
            with torch.no_grad():
                last_v = local.critic(o_last).numpy()
                v_old = local.critic(obs_t).numpy()
            _, ret = compute_advantages(
                np.asarray(rew)[:, None], v_old[:, None], np.asarray(term)[:, None],
                np.asarray(trunc)[:, None], np.asarray(final_v)[:, None], last_v, config.gamma)
            ret = torch.from_numpy(ret[:, 0])
            masks = None if mask_buf[0] is None else torch.stack(mask_buf)
            logp, ent = local.actor.evaluate(obs_t, torch.stack(act_buf), masks)
            values = local.critic(obs_t)
            adv = (ret - values).detach()
            policy_loss = -(logp * adv).mean()
            value_loss = 0.5 * ((ret - values) ** 2).mean()
            loss = policy_loss + config.vf_coef * value_loss - config.ent_coef * ent.mean()
            local.zero_grad()
            loss.backward()
            if config.max_grad_norm > 0:
                nn.utils.clip_grad_norm_(local.parameters(), config.max_grad_norm)
            for p_shared, p_local in zip(model.parameters(), local.parameters()):
                p_shared.grad = p_local.grad  # this process's view of the shared params
            optimizer.step()
            stats.append((float(policy_loss.detach()), float(value_loss.detach()),
                          float(ent.detach().mean()),
                          explained_variance(values.detach(), ret)))
            if len(stats) >= config.log_interval:
                messages.put(('update', rank, np.nanmean(np.asarray(stats), 0).tolist(),
                              len(stats)))
                stats = []
        messages.put(('exit', rank, None))
    except BaseException:  # report, never hang the main process
        messages.put(('error', rank, traceback.format_exc()))


def _budget_hit(config, episodes: int, steps: int, counters) -> bool:
    if episodes >= counters['budget_episodes']:
        return True
    return counters['budget_steps'] is not None and steps >= counters['budget_steps']


class A3CRunner:
    """Owns the shared model / optimiser, spawns and supervises the workers.

    ``env_fn()`` makes a worker's env with the (skill, object) action of ManipulationEnv;
    the worker's `Policy` turns the flat actor's indices into it.
    """

    def __init__(self, env_fn, obs_dim, n_objects, config, logger, seed, budget_episodes,
                 budget_steps=None, on_episode=None):
        self.env_fn, self.cfg, self.logger, self.seed = env_fn, config, logger, seed
        self.budget_episodes, self.budget_steps = budget_episodes, budget_steps
        self.on_episode = on_episode
        self.model = ActorCritic(obs_dim, n_objects, tuple(config.hidden_sizes),
                                 config.activation)
        self.model.obs_dim, self.model.n_objects = obs_dim, n_objects
        self.model.share_memory()
        self.optimizer = SharedAdam(self.model.parameters(), lr=config.learning_rate)
        self.global_step = self.episodes = self.updates = 0
        self.elapsed = 0.0
        self.launches = 0  # how many times workers were started (fresh seeds on resume)

    # -- persistence ------------------------------------------------------------------------
    def learner_state(self) -> dict:
        return {'actor': self.model.actor.state_dict(), 'critic': self.model.critic.state_dict(),
                'optimizer': self.optimizer.state_dict()}

    def load_learner_state(self, state: dict) -> None:
        self.model.actor.load_state_dict(state['actor'])
        self.model.critic.load_state_dict(state['critic'])
        self.optimizer.load_state_dict(state['optimizer'])

    def state_dict(self) -> dict:
        return {'global_step': self.global_step, 'episodes': self.episodes,
                'updates': self.updates, 'elapsed': self.wall_time(), 'launches': self.launches}

    def load_state_dict(self, state: dict) -> None:
        self.global_step, self.episodes = state['global_step'], state['episodes']
        self.updates, self.elapsed = state['updates'], state['elapsed']
        self.launches = state['launches']

    def wall_time(self) -> float:
        t0 = getattr(self, '_t0', None)
        return self.elapsed + (time.perf_counter() - t0 if t0 else 0.0)

    def finished(self) -> bool:
        if self.episodes >= self.budget_episodes:
            return True
        return self.budget_steps is not None and self.global_step >= self.budget_steps

    # -- run --------------------------------------------------------------------------------
    def run(self, should_stop=lambda: False, on_checkpoint=None) -> str:
        """Run the workers until the budget ('done') or `should_stop()` ('interrupted').

        Workers are always stopped and joined (terminated after a grace period) before
        this returns or raises.
        """
        if self.finished():
            return 'done'
        cfg = self.cfg
        if mp.current_process().daemon:
            raise RuntimeError('A3C starts worker processes, which a daemonic process may not '
                               'do: run it from a subprocess or a ProcessPoolExecutor, not '
                               'from a multiprocessing.Pool worker')
        ctx = mp.get_context(cfg.start_method)
        stop = ctx.Event()
        messages = ctx.Queue()
        counters = {'lock': ctx.Lock(), 'steps': ctx.Value('q', self.global_step, lock=False),
                    'episodes': ctx.Value('q', self.episodes, lock=False),
                    'budget_episodes': self.budget_episodes, 'budget_steps': self.budget_steps}
        base = self.seed + 10_007 * self.launches  # fresh worker seeds after a resume
        self.launches += 1
        workers = [ctx.Process(target=_worker, daemon=True, name=f'a3c-worker-{rank}',
                               args=(rank, self.env_fn, self.model, self.optimizer, cfg,
                                     base + 1000 * rank, counters, stop, messages))
                   for rank in range(cfg.num_workers)]
        self._t0 = time.perf_counter()
        last_ckpt = time.perf_counter()
        last_rate = (time.perf_counter(), self.global_step)
        alive = set(range(cfg.num_workers))
        status = 'done'
        try:
            for w in workers:
                w.start()
            while alive:
                if should_stop() and not stop.is_set():
                    status = 'interrupted'
                    stop.set()
                try:
                    msg = messages.get(timeout=0.2)
                except queue_mod.Empty:
                    if not any(w.is_alive() for w in workers):
                        raise RuntimeError('A3C workers died without reporting') from None
                    continue
                kind, rank = msg[0], msg[1]
                if kind == 'episode':
                    self._episode(*msg[2:])
                    if self.finished():
                        stop.set()
                elif kind == 'update':
                    means = msg[2]
                    now = time.perf_counter()
                    rate = (self.global_step - last_rate[1]) / max(now - last_rate[0], 1e-9)
                    last_rate = (now, self.global_step)
                    self.updates += 1
                    self.logger.update({
                        'update': self.updates, 'global_step': self.global_step,
                        'episodes': self.episodes, 'policy_loss': means[0],
                        'value_loss': means[1], 'entropy': means[2],
                        'explained_variance': means[3], 'steps_per_second': rate,
                        'learning_rate': cfg.learning_rate, 'wall_time': self.wall_time()})
                elif kind == 'exit':
                    alive.discard(rank)
                elif kind == 'error':
                    raise RuntimeError(f'A3C worker {rank} failed:\n{msg[2]}')
                if on_checkpoint is not None and time.perf_counter() - last_ckpt > \
                        cfg.checkpoint_interval:
                    on_checkpoint(self)
                    last_ckpt = time.perf_counter()
            return status
        finally:
            stop.set()
            self._shutdown(workers, messages)
            self.elapsed = self.wall_time()
            self._t0 = None

    def _episode(self, reward, length, success, step) -> None:
        self.global_step = max(self.global_step, int(step))
        if self.finished():
            return  # a worker finished one more episode while stopping
        self.episodes += 1
        row = {'episode': self.episodes, 'global_step': int(step), 'episode_reward': reward,
               'episode_length': int(length), 'success': bool(success),
               'wall_time': self.wall_time()}
        self.logger.episode(row)
        if self.on_episode is not None:
            self.on_episode(row)

    @staticmethod
    def _shutdown(workers, messages, grace: float = 10.0) -> None:
        """Join the workers (draining the queue so none blocks on a full pipe), then
        terminate / kill stragglers; never leave processes behind."""
        deadline = time.monotonic() + grace
        while any(w.is_alive() for w in workers if w.pid is not None) and \
                time.monotonic() < deadline:
            try:
                messages.get(timeout=0.05)
            except (queue_mod.Empty, OSError, EOFError):
                pass
        for w in workers:
            if w.pid is None:
                continue
            if w.is_alive():
                w.terminate()
                w.join(2.0)
            if w.is_alive():
                w.kill()
            w.join()
        messages.close()
        messages.join_thread()
