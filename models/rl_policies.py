"""The four lane-following policies of seed 004 in plain torch: CNN, CNN on 5 stacked frames,
CNN + LSTM, CNN + GTrXL. Each is an actor-critic (a Gaussian over the two wheel actions with a
learned log std, and a value) over one shared CNN encoder.

Every policy runs on sequences: ``forward_seq(obs (B, T, 3, 84, 84) in [0, 1], is_init (B, T)
bool, state) -> (mean (B, T, 2), value (B, T), next state)``; ``is_init[:, t]`` forgets the
state before step t (a new episode inside a training chunk), and ``state`` is the tuple of
tensors in ``core.e2e.SPECS[name].state`` order (batch first; all zeros = no past). One step
(``T = 1``) is exactly what the ONNX model (``OnnxStep``) runs per frame, so training on
chunks of ``SEQ_LEN`` steps (truncated backpropagation through time for the LSTM; the
transformer-XL segment for GTrXL) and driving frame by frame compute the same function.

- ``cnn``: encoder -> heads. ``stack``: the state holds the 4 frames before this one (15
  channels into the encoder). ``lstm``: encoder -> LSTM(``LSTM_HIDDEN``) -> heads.
- ``gtrxl``: encoder -> linear to ``GTRXL_DIM`` -> ``GTRXL_LAYERS`` gated transformer-XL
  blocks (Parisotto et al. 2020: pre-layer-norm multi-head attention and MLP, each merged
  into the stream by a GRU gate with bias 2 so a block starts near the identity), each
  attending to its own input at this step and the ``GTRXL_MEMORY`` steps before (the memory
  of past embeddings, no gradient through it, with a learned relative-position bias) -> heads.
  The memory mask marks which memory slots belong to this episode.
"""
from __future__ import annotations

import torch
from torch import nn

from multicam_drive.core import e2e

SEQ_LEN = 64              # training chunk: BPTT / transformer-XL segment length
ENC_DIM = 256
NAMES = {'cnn': 'cnn_ppo', 'stack': 'stack_ppo', 'lstm': 'lstm_ppo', 'gtrxl': 'gtrxl_ppo'}
_NEG = -1e9


class Encoder(nn.Module):
    """The CNN: 8x8/4 -> 4x4/2 -> 3x3/1 convolutions (16, 32, 32 channels) -> 256."""

    def __init__(self, in_ch: int = 3):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_ch, 16, 8, 4), nn.ReLU(),
            nn.Conv2d(16, 32, 4, 2), nn.ReLU(),
            nn.Conv2d(32, 32, 3, 1), nn.ReLU(),
            nn.Flatten(), nn.Linear(32 * 7 * 7, ENC_DIM), nn.ReLU())

    def forward(self, x):
        return self.net(x)


class RLPolicy(nn.Module):
    kind = 'cnn'

    def __init__(self, feat: int = ENC_DIM, in_ch: int = 3):
        super().__init__()
        self.encoder = Encoder(in_ch)
        self.mean = nn.Linear(feat, 2)
        self.value = nn.Linear(feat, 1)
        self.log_std = nn.Parameter(torch.full((2,), -0.5))
        nn.init.orthogonal_(self.mean.weight, 0.01)
        nn.init.zeros_(self.mean.bias)
        nn.init.orthogonal_(self.value.weight, 1.0)
        nn.init.zeros_(self.value.bias)

    @property
    def name(self) -> str:
        return NAMES[self.kind]

    def state_shapes(self) -> tuple[tuple[str, tuple[int, ...]], ...]:
        return e2e.SPECS[self.name].state

    def initial_state(self, batch: int) -> tuple[torch.Tensor, ...]:
        return tuple(torch.zeros(batch, *shape) for _, shape in self.state_shapes())

    def _encode(self, obs):
        b, t = obs.shape[:2]
        return self.encoder(obs.reshape(b * t, *obs.shape[2:])).reshape(b, t, -1)

    def core(self, feats, is_init, state):
        return feats, state

    def forward_seq(self, obs, is_init, state=()):
        feats, nxt = self.core(self._encode_all(obs, is_init, state), is_init, state)
        return self.mean(feats), self.value(feats)[..., 0], nxt

    def _encode_all(self, obs, is_init, state):
        return self._encode(obs)


class CNNPolicy(RLPolicy):
    kind = 'cnn'


class StackPolicy(RLPolicy):
    """The state is the previous ``STACK_FRAMES - 1`` frames, oldest first."""

    kind = 'stack'

    def __init__(self):
        super().__init__(in_ch=3 * e2e.STACK_FRAMES)
        self._stacked_state = None

    def _encode_all(self, obs, is_init, state):
        (prev,) = state
        stacks = []
        for t in range(obs.shape[1]):
            keep = (~is_init[:, t]).to(obs.dtype)[:, None, None, None]
            full = torch.cat([prev * keep, obs[:, t]], dim=1)
            stacks.append(full)
            prev = full[:, 3:]
        self._stacked_state = (prev,)
        x = torch.stack(stacks, dim=1)
        return self._encode(x)

    def core(self, feats, is_init, state):
        return feats, self._stacked_state


class LSTMPolicy(RLPolicy):
    kind = 'lstm'

    def __init__(self):
        super().__init__(feat=e2e.LSTM_HIDDEN)
        self.cell = nn.LSTMCell(ENC_DIM, e2e.LSTM_HIDDEN)

    def core(self, feats, is_init, state):
        h, c = state
        outs = []
        for t in range(feats.shape[1]):
            keep = (~is_init[:, t]).to(feats.dtype)[:, None]
            h, c = self.cell(feats[:, t], (h * keep, c * keep))
            outs.append(h)
        return torch.stack(outs, dim=1), (h, c)


class GRUGate(nn.Module):
    """GTrXL's gate: r = s(W_r y + U_r x), z = s(W_z y + U_z x - b), h = tanh(W_g y +
    U_g (r * x)), out = (1 - z) x + z h (b = 2: the block starts close to the identity)."""

    def __init__(self, d: int, bias: float = 2.0):
        super().__init__()
        self.w = nn.Linear(d, 3 * d, bias=False)
        self.u_rz = nn.Linear(d, 2 * d)
        self.u_g = nn.Linear(d, d)
        self.bias = bias

    def forward(self, x, y):
        wr, wz, wg = self.w(y).chunk(3, dim=-1)
        ur, uz = self.u_rz(x).chunk(2, dim=-1)
        r = torch.sigmoid(wr + ur)
        z = torch.sigmoid(wz + uz - self.bias)
        h = torch.tanh(wg + self.u_g(r * x))
        return (1 - z) * x + z * h


class GTrXLBlock(nn.Module):
    def __init__(self, d: int, heads: int, mem: int, mlp: int):
        super().__init__()
        self.heads, self.dh, self.mem = heads, d // heads, mem
        self.ln_q = nn.LayerNorm(d)
        self.ln_kv = nn.LayerNorm(d)
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.o = nn.Linear(d, d)
        self.rel_bias = nn.Parameter(torch.zeros(heads, mem + 1))
        self.gate1 = GRUGate(d)
        self.ln2 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, mlp), nn.ReLU(), nn.Linear(mlp, d))
        self.gate2 = GRUGate(d)

    def forward(self, h, mem, allowed, dist):
        """h (B, T, D) this segment's inputs, mem (B, M, D) the memory, allowed (B, T, M + T)
        bool, dist (T, M + T) long relative distance in [0, M]."""
        b, t, d = h.shape
        kv_in = torch.cat([mem, h], dim=1)
        q = self.q(self.ln_q(h)).reshape(b, t, self.heads, self.dh).transpose(1, 2)
        k, v = self.kv(self.ln_kv(kv_in)).chunk(2, dim=-1)
        k = k.reshape(b, -1, self.heads, self.dh).transpose(1, 2)
        v = v.reshape(b, -1, self.heads, self.dh).transpose(1, 2)
        scores = q @ k.transpose(-1, -2) * (self.dh ** -0.5) + self.rel_bias[:, dist][None]
        scores = scores.masked_fill(~allowed[:, None], _NEG)
        att = torch.softmax(scores, dim=-1) @ v
        y = self.o(att.transpose(1, 2).reshape(b, t, d))
        x = self.gate1(h, torch.relu(y))
        return self.gate2(x, torch.relu(self.mlp(self.ln2(x))))


class GTrXLPolicy(RLPolicy):
    kind = 'gtrxl'

    def __init__(self, heads: int = 2, mlp: int = 256):
        d = e2e.GTRXL_DIM
        super().__init__(feat=d)
        self.inp = nn.Linear(ENC_DIM, d)
        self.blocks = nn.ModuleList(GTrXLBlock(d, heads, e2e.GTRXL_MEMORY, mlp)
                                    for _ in range(e2e.GTRXL_LAYERS))

    def core(self, feats, is_init, state):
        memory, mmask = state                       # (B, L, M, D), (B, M) 1 = this episode
        b, t, _ = feats.shape
        m = e2e.GTRXL_MEMORY
        ep = torch.cumsum(is_init.to(torch.long), dim=1)             # (B, T) episode index
        qpos = torch.arange(t)
        kpos = torch.cat([torch.arange(-m, 0), qpos])                # (M + T,)
        dist = qpos[:, None] - kpos[None, :]                         # (T, M + T)
        in_window = (dist >= 0) & (dist <= m)
        mem_ok = (mmask > 0.5)[:, None, :] & (ep == 0)[:, :, None]   # (B, T, M)
        seg_ok = ep[:, :, None] == ep[:, None, :]                    # (B, T, T)
        allowed = torch.cat([mem_ok, seg_ok], dim=2) & in_window[None]
        dist = dist.clamp(0, m)
        h = torch.relu(self.inp(feats))
        new_mem = []
        for i, blk in enumerate(self.blocks):
            mem_i = memory[:, i].detach()
            new_mem.append(torch.cat([mem_i, h.detach()], dim=1)[:, -m:])
            h = blk(h, mem_i, allowed, dist)
        last = ep[:, -1:]
        valid = torch.cat([(mmask > 0.5) & (last == 0), ep == last], dim=1)[:, -m:]
        return h, (torch.stack(new_mem, dim=1), valid.to(feats.dtype))


POLICY_CLASSES = {'cnn': CNNPolicy, 'stack': StackPolicy, 'lstm': LSTMPolicy,
                  'gtrxl': GTrXLPolicy}


def make_policy(kind: str) -> RLPolicy:
    if kind not in POLICY_CLASSES:
        raise ValueError(f'policy must be one of {", ".join(POLICY_CLASSES)}, got {kind!r}')
    return POLICY_CLASSES[kind]()


def parameter_counts(net: nn.Module) -> tuple[int, int]:
    """(total, learnable) parameters."""
    total = sum(p.numel() for p in net.parameters())
    return total, sum(p.numel() for p in net.parameters() if p.requires_grad)


class OnnxStep(nn.Module):
    """One frame for ONNX: ``image`` (N, 3, 84, 84) in [0, 1] and the state inputs ->
    ``outputs`` (N, 3, 2), the action mean repeated on the three command rows (these
    policies know no route command), and ``<state>_out``."""

    def __init__(self, policy: RLPolicy):
        super().__init__()
        self.policy = policy

    def forward(self, image, *state):
        obs = image[:, None]
        is_init = torch.zeros(image.shape[0], 1, dtype=torch.bool)
        mean, _, nxt = self.policy.forward_seq(obs, is_init, tuple(state))
        out = mean[:, 0][:, None, :].expand(-1, 3, -1)
        return (out, *nxt)


def load_rl(path) -> tuple[RLPolicy, dict]:
    """(policy, checkpoint) from a ``train-rl`` checkpoint (``best.pt`` / ``last.pt``)."""
    from multicam_drive.models.checkpoint import load_checkpoint, load_state

    ck = load_checkpoint(path, 'rl')
    net = make_policy(ck['config']['kind'])
    load_state(net, ck['state_dict'], path)
    return net.eval(), ck
