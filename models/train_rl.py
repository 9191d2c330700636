"""`multicam-drive train-rl`: one of seed 004's lane-following policies (cnn, stack, lstm,
gtrxl; ``models.rl_policies``) trained by PPO in the lane gym (``multicam_drive.sim.lane_gym``).

PPO is TorchRL's: ``ClipPPOLoss`` (the clipped surrogate, the value loss, per-minibatch
advantage normalisation) on advantages from TorchRL's ``generalized_advantage_estimate``.
TorchRL rather than RLlib because it is a library of loss and estimator functions that runs
in this one process (no cluster runtime to start on two shared cores, a 256-step smoke run in
seconds) while any torch module, recurrent or not, can feed it; and rather than
Stable-Baselines3, whose recurrent PPO covers an LSTM only. Every policy gets the same PPO,
the same hyperparameters and the same env-step budget; only the network differs.

Rollouts: ``--envs`` gyms stepped in lock step with one batched forward per step, ``--rollout``
steps each per iteration, cut into chunks of ``rl_policies.SEQ_LEN`` (64) steps that keep the
policy's state at their start (the LSTM's (h, c), the GTrXL memory, the frame stack) and an
``is_init`` flag where an episode began, so a minibatch of chunks replays each step with the
state it was acted on (truncated BPTT over 64 steps for the LSTM, a 64-step segment with its
64-step memory for GTrXL). The memoryless CNN is trained on the same chunks.

Writes to ``--out``: ``last.pt`` (every iteration, what ``--resume`` continues), ``best.pt``
(the best mean episode reward over the last 20 episodes), ``history.json``, ``curves.png``
and ``<policy>_ppo.onnx`` exported from ``best.pt`` (the state as explicit inputs/outputs,
``export_rl``). Checkpoints are dicts of tensors and JSON-able values
(``torch.load(weights_only=True)``).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

KINDS = ('cnn', 'stack', 'lstm', 'gtrxl')
RECENT = 20          # episodes in the "mean episode reward" of the curve and the checkpoint


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--policy', required=True, choices=KINDS)
    parser.add_argument('--steps', type=int, required=True, help='env steps in all')
    parser.add_argument('--out', required=True, help='output folder')
    parser.add_argument('--resume', action='store_true', help='continue from OUT/last.pt')
    parser.add_argument('--envs', type=int, default=4, help='gyms stepped in lock step')
    parser.add_argument('--rollout', type=int, default=256,
                        help='steps per gym per iteration (a multiple of 64)')
    parser.add_argument('--epochs', type=int, default=8, help='PPO epochs per iteration')
    parser.add_argument('--minibatch', type=int, default=4, help='chunks of 64 steps per '
                        'minibatch')
    parser.add_argument('--lr', type=float, default=5e-4)
    parser.add_argument('--gamma', type=float, default=0.99)
    parser.add_argument('--lmbda', type=float, default=0.95)
    parser.add_argument('--clip', type=float, default=0.2)
    parser.add_argument('--grad-clip', type=float, default=0.5)
    parser.add_argument('--worlds', type=int, default=8,
                        help='world seeds 0..N-1 of each family (easy and hard) to train on')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--threads', type=int, default=1, help='torch threads')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def _to_input(obs_u8):
    """uint8 (..., 84, 84, 3) tensor -> float (..., 3, 84, 84) in [0, 1] (core.e2e
    rl_normalise in torch)."""
    import torch

    return obs_u8.to(torch.float32).movedim(-1, -3) * (1.0 / 255.0)


def _loss_module(clip: float):
    """TorchRL's ClipPPOLoss over predictions the caller computed for a whole chunk: its
    actor and critic read them from the tensordict (``pred_loc``, ``pred_scale``,
    ``pred_value``), so the recurrent network runs once per minibatch with its state."""
    import torch
    from tensordict.nn import TensorDictModule
    from torchrl.modules import IndependentNormal, ProbabilisticActor
    from torchrl.objectives import ClipPPOLoss

    class _Pass(torch.nn.Module):
        def forward(self, *xs):
            return xs if len(xs) > 1 else xs[0]

    actor = ProbabilisticActor(
        TensorDictModule(_Pass(), in_keys=['pred_loc', 'pred_scale'], out_keys=['loc', 'scale']),
        in_keys=['loc', 'scale'], distribution_class=IndependentNormal, return_log_prob=True)
    critic = TensorDictModule(_Pass(), in_keys=['pred_value'], out_keys=['state_value'])
    return ClipPPOLoss(actor, critic, clip_epsilon=clip, entropy_bonus=False,
                       critic_coeff=0.5, normalize_advantage=True, functional=False)


class Trainer:
    def __init__(self, args):
        import torch

        from multicam_drive.models.rl_policies import SEQ_LEN, make_policy
        from multicam_drive.sim.lane_gym import make_env

        if args.rollout % SEQ_LEN:
            raise ValueError(f'--rollout must be a multiple of {SEQ_LEN}')
        self.args = args
        torch.set_num_threads(max(1, args.threads))
        torch.manual_seed(args.seed)
        self.rng = np.random.default_rng(args.seed)
        self.net = make_policy(args.policy)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=args.lr, eps=1e-5)
        self.loss = _loss_module(args.clip)
        self.envs = [make_env('mixed', seeds=range(args.worlds), perturb_start=True)
                     for _ in range(args.envs)]
        self.steps = 0
        self.iteration = 0
        self.history: list[dict] = []
        self.episodes: list[dict] = []
        self.best = -math.inf
        self.wall = 0.0

    # ------------------------------------------------------------------ checkpoints
    def payload(self, full: bool) -> dict:
        from multicam_drive.core.e2e import SPECS
        from multicam_drive.models.rl_policies import NAMES

        a = self.args
        out = {'kind': 'rl', 'policy': NAMES[a.policy],
               'config': {'kind': a.policy, 'lr': a.lr, 'gamma': a.gamma, 'lmbda': a.lmbda,
                          'clip': a.clip, 'grad_clip': a.grad_clip, 'epochs': a.epochs,
                          'envs': a.envs, 'rollout': a.rollout, 'minibatch': a.minibatch,
                          'worlds': a.worlds, 'seed': a.seed,
                          'state': [list(s) for s in SPECS[NAMES[a.policy]].state]},
               'state_dict': self.net.state_dict(), 'steps': self.steps,
               'best_mean_reward': self.best, 'wall_s': self.wall}
        if full:
            out.update(optimizer=self.opt.state_dict(), history=self.history,
                       episodes=self.episodes, iteration=self.iteration)
        return out

    def resume(self, path: Path) -> None:
        from multicam_drive.models.checkpoint import load_checkpoint

        ck = load_checkpoint(path, 'rl')
        self.net.load_state_dict(ck['state_dict'])
        self.opt.load_state_dict(ck['optimizer'])
        self.steps, self.iteration = int(ck['steps']), int(ck['iteration'])
        self.history, self.episodes = list(ck['history']), list(ck['episodes'])
        self.best, self.wall = float(ck['best_mean_reward']), float(ck['wall_s'])
        self.rng = np.random.default_rng([self.args.seed, self.iteration])

    # ------------------------------------------------------------------ rollouts
    def _reset(self, i: int):
        obs, _ = self.envs[i].reset(seed=int(self.rng.integers(1 << 31)))
        self._ret[i] = 0.0
        self._len[i] = 0
        return obs

    def start(self) -> None:
        import torch

        n = self.args.envs
        self._ret = np.zeros(n)
        self._len = np.zeros(n, np.int64)
        self.obs = torch.from_numpy(np.stack([self._reset(i) for i in range(n)]))
        self.state = self.net.initial_state(n)
        self.is_init = torch.ones(n, dtype=torch.bool)

    def rollout(self) -> dict:
        import torch

        from multicam_drive.models.rl_policies import SEQ_LEN

        n, r = self.args.envs, self.args.rollout
        buf = {'obs': torch.empty(n, r, *self.obs.shape[1:], dtype=torch.uint8),
               'is_init': torch.empty(n, r, dtype=torch.bool),
               'action': torch.empty(n, r, 2), 'logp': torch.empty(n, r),
               'value': torch.empty(n, r), 'reward': torch.empty(n, r),
               'terminated': torch.zeros(n, r, dtype=torch.bool),
               'done': torch.zeros(n, r, dtype=torch.bool),
               'trunc': torch.zeros(n, r, dtype=torch.bool)}
        chunk_state = [torch.empty(n, r // SEQ_LEN, *s.shape[1:]) for s in self.state]
        self.net.eval()
        std = self.net.log_std.detach().exp()
        with torch.no_grad():
            for t in range(r):
                if t % SEQ_LEN == 0:
                    for cs, s in zip(chunk_state, self.state):
                        cs[:, t // SEQ_LEN] = s
                buf['obs'][:, t] = self.obs
                buf['is_init'][:, t] = self.is_init
                mean, value, nxt = self.net.forward_seq(_to_input(self.obs)[:, None],
                                                        self.is_init[:, None], self.state)
                mean, value = mean[:, 0], value[:, 0]
                act = mean + std * torch.randn(mean.shape)
                logp = torch.distributions.Normal(mean, std).log_prob(act).sum(-1)
                buf['action'][:, t], buf['logp'][:, t], buf['value'][:, t] = act, logp, value
                new_obs, init = [], torch.zeros(n, dtype=torch.bool)
                for i, env in enumerate(self.envs):
                    o, rew, term, trunc, _ = env.step(act[i].numpy())
                    self._ret[i] += rew
                    self._len[i] += 1
                    buf['reward'][i, t] = rew
                    if term or trunc:
                        self.episodes.append({'steps': self.steps + (t + 1) * n,
                                              'reward': float(self._ret[i]),
                                              'length': int(self._len[i]),
                                              'terminated': bool(term)})
                        buf['terminated'][i, t], buf['done'][i, t] = term, True
                        buf['trunc'][i, t] = trunc and not term
                        o = self._reset(i)
                        init[i] = True
                    new_obs.append(o)
                keep = (~init).to(torch.float32)
                self.state = tuple(s * keep.reshape(-1, *([1] * (s.dim() - 1))) for s in nxt)
                self.obs = torch.from_numpy(np.stack(new_obs))
                self.is_init = init
            _, boot, _ = self.net.forward_seq(_to_input(self.obs)[:, None],
                                              self.is_init[:, None], self.state)
        buf['chunk_state'] = chunk_state
        buf['boot'] = boot[:, 0]
        return buf

    def advantages(self, buf: dict):
        import torch
        from torchrl.objectives.value.functional import generalized_advantage_estimate

        v = buf['value']
        nxt = torch.cat([v[:, 1:], buf['boot'][:, None]], dim=1)
        # a time-limit cut is no end of the task: bootstrap it from its own last value (the
        # next step in the buffer is already the next episode's first)
        nxt = torch.where(buf['trunc'], v, nxt)
        adv, target = generalized_advantage_estimate(
            self.args.gamma, self.args.lmbda, v[..., None], nxt[..., None],
            buf['reward'][..., None], buf['done'][..., None], buf['terminated'][..., None])
        return adv[..., 0], target[..., 0]

    def update(self, buf: dict) -> dict:
        import torch
        from tensordict import TensorDict

        from multicam_drive.models.rl_policies import SEQ_LEN

        a = self.args
        adv, target = self.advantages(buf)
        n, r = buf['reward'].shape
        nc = r // SEQ_LEN

        def chunks(x):
            return x.reshape(n * nc, SEQ_LEN, *x.shape[2:])

        obs, init = chunks(buf['obs']), chunks(buf['is_init'])
        act, logp = chunks(buf['action']), chunks(buf['logp'])
        adv, target = chunks(adv), chunks(target)
        states = [s.reshape(n * nc, *s.shape[2:]) for s in buf['chunk_state']]
        self.net.train()
        stats: dict[str, list[float]] = {}
        for _ in range(a.epochs):
            perm = torch.from_numpy(self.rng.permutation(n * nc))
            for lo in range(0, n * nc, a.minibatch):
                idx = perm[lo:lo + a.minibatch]
                mean, value, _ = self.net.forward_seq(_to_input(obs[idx]), init[idx],
                                                      tuple(s[idx] for s in states))
                m = idx.numel() * SEQ_LEN
                td = TensorDict({
                    'pred_loc': mean.reshape(m, 2),
                    'pred_scale': self.net.log_std.exp().expand(m, 2),
                    'pred_value': value.reshape(m, 1),
                    'action': act[idx].reshape(m, 2),
                    'action_log_prob': logp[idx].reshape(m),
                    'advantage': adv[idx].reshape(m, 1),
                    'value_target': target[idx].reshape(m, 1)}, batch_size=[m])
                out = self.loss(td)
                total = out['loss_objective'] + out['loss_critic']
                self.opt.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(self.net.parameters(), a.grad_clip)
                self.opt.step()
                for k in ('loss_objective', 'loss_critic', 'clip_fraction', 'kl_approx'):
                    stats.setdefault(k, []).append(float(out[k].detach()))
        return {k: float(np.mean(v)) for k, v in stats.items()}

    def mean_reward(self) -> float | None:
        eps = self.episodes[-RECENT:]
        return float(np.mean([e['reward'] for e in eps])) if len(eps) >= 4 else None

    def close(self) -> None:
        for env in self.envs:
            env.close()


def write_curves(path: Path, history: list[dict], title: str) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    s = [h['steps'] for h in history]
    ax[0].plot(s, [h['mean_reward'] if h['mean_reward'] is not None else np.nan
                   for h in history])
    ax[0].set_xlabel('env steps')
    ax[0].set_ylabel(f'mean episode reward (last {RECENT})')
    ax[1].plot(s, [h['mean_length'] if h['mean_length'] is not None else np.nan
                   for h in history])
    ax[1].set_xlabel('env steps')
    ax[1].set_ylabel('mean episode length (steps)')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def export_rl(net, path: str | Path, extra: dict | None = None, seed: int = 0) -> float:
    """Export a policy (``rl_policies.OnnxStep``): inputs ``image`` (N, 3, 84, 84) and the
    spec's state inputs, outputs ``outputs`` (N, 3, 2) and ``<state>_out``; e2e metadata.
    Returns max |onnx - torch| over two steps from a zero state on seeded random images."""
    import warnings

    import onnx
    import torch

    from multicam_drive.core.e2e import SPECS
    from multicam_drive.models.export import E2E_FORMAT, OPSET
    from multicam_drive.models.rl_policies import OnnxStep
    from multicam_drive.models.runtime import PolicyRuntime

    sp = SPECS[net.name]
    step = OnnxStep(net.eval()).eval()
    gen = torch.Generator().manual_seed(seed)
    image = torch.rand(2, *sp.input_shape, generator=gen)
    state = net.initial_state(2)
    names_in = ['image'] + [n for n, _ in sp.state]
    names_out = ['outputs'] + [f'{n}_out' for n, _ in sp.state]
    dyn = {n: {0: 'batch'} for n in names_in + names_out}
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        torch.onnx.export(step, (image, *state), str(tmp), input_names=names_in,
                          output_names=names_out, dynamic_axes=dyn, opset_version=OPSET,
                          dynamo=False, do_constant_folding=True)
    model = onnx.load(str(tmp))
    meta = {'format': E2E_FORMAT, 'kind': 'e2e', 'policy': sp.name, 'k': str(sp.k),
            'input_shape': list(sp.input_shape), 'cameras': list(sp.cameras),
            'state': [[n, list(s)] for n, s in sp.state], **(extra or {})}
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v if isinstance(v, str) else json.dumps(v)
    onnx.save(model, str(tmp))
    tmp.replace(path)
    # parity: two steps, the second on the state the first returned
    rt = PolicyRuntime(path)
    diff = 0.0
    st_t, st_o = state, {n: s.numpy() for (n, _), s in zip(sp.state, state)}
    for _ in range(2):
        img = torch.rand(2, *sp.input_shape, generator=gen)
        with torch.no_grad():
            ref = step(img, *st_t)
        out, st_o = rt.run_state(img.numpy(), st_o)
        diff = max(diff, float(np.max(np.abs(ref[0].numpy() - out))))
        for (n, _), r in zip(sp.state, ref[1:]):
            diff = max(diff, float(np.max(np.abs(r.numpy() - st_o[n]))))
        st_t = tuple(ref[1:])
    return diff


def train_rl(args) -> dict:
    import torch
    from tqdm import tqdm

    from multicam_drive.models.checkpoint import save_checkpoint
    from multicam_drive.models.rl_policies import NAMES, load_rl, parameter_counts

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tr = Trainer(args)
    if args.resume:
        tr.resume(out / 'last.pt')
    tr.start()
    name = NAMES[args.policy]
    total, _ = parameter_counts(tr.net)
    bar = tqdm(total=args.steps, initial=min(tr.steps, args.steps), unit='step',
               disable=args.no_progress, desc=name)
    per_iter = args.envs * args.rollout
    try:
        while tr.steps < args.steps:
            t0, c0 = time.perf_counter(), time.process_time()
            buf = tr.rollout()
            t1 = time.perf_counter()
            stats = tr.update(buf)
            tr.steps += per_iter
            tr.iteration += 1
            dt = time.perf_counter() - t0
            tr.wall += dt
            mean_r = tr.mean_reward()
            eps = tr.episodes[-RECENT:]
            tr.history.append({'steps': tr.steps, 'iteration': tr.iteration,
                               'mean_reward': mean_r,
                               'mean_length': float(np.mean([e['length'] for e in eps]))
                               if len(eps) >= 4 else None,
                               'rollout_s': t1 - t0, 'update_s': time.perf_counter() - t1,
                               'cpu_s': time.process_time() - c0, 'wall_s': tr.wall,
                               'log_std': tr.net.log_std.detach().tolist(), **stats})
            if mean_r is not None and mean_r > tr.best:
                tr.best = mean_r
                save_checkpoint(out / 'best.pt', tr.payload(full=False))
            save_checkpoint(out / 'last.pt', tr.payload(full=True))
            (out / 'history.json').write_text(json.dumps(tr.history, indent=1))
            write_curves(out / 'curves.png', tr.history,
                         f'{name}: PPO, {total / 1e6:.2f} M parameters')
            bar.update(per_iter)
            bar.set_postfix(reward=f'{mean_r:.1f}' if mean_r is not None else '-',
                            sps=f'{per_iter / dt:.0f}')
    finally:
        bar.close()
        tr.close()
    best = out / 'best.pt' if (out / 'best.pt').is_file() else out / 'last.pt'
    net, ck = load_rl(best)
    onnx_path = out / f'{name}.onnx'
    diff = export_rl(net, onnx_path, {'steps': str(ck['steps']),
                                     'best_mean_reward': str(ck['best_mean_reward']),
                                     'config': ck['config']})
    del torch
    return {'policy': name, 'steps': tr.steps, 'wall_s': round(tr.wall, 1),
            'cpu_s': round(sum(h['cpu_s'] for h in tr.history), 1),
            'best_mean_reward': tr.best, 'parameters': total, 'onnx': str(onnx_path),
            'max_abs_diff': diff}


def run(args) -> int:
    summary = train_rl(args)
    print(json.dumps(summary))
    return 0
