"""Building blocks of the WHAM network (spec §2.2), with the official attribute names.

Every module's parameter names and shapes equal those of the official ``lib/models/layers``
modules, so an official ``state_dict`` loads strictly. The recurrent modules run **per frame**
and feed their own previous prediction back (spec §7 "Autoregression"); a sequence-level LSTM
call would give different results.

Speed: in one autoregressive step only the fed-back columns of the first LSTM layer's input and
the hidden states are new, so the input projection of everything else (motion context, camera
angular velocity) is computed for all frames at once (one matrix product), and each layer step is
a single fused ``torch.lstm_cell`` call. The per-step work is then bounded by streaming the
recurrent weight matrices through the memory system (see docs/stage-solvers.md, Speed).

These modules implement inference only: dropout layers exist for state-dict parity and are
never applied.
"""
from __future__ import annotations

import torch
from torch import nn
import torch.nn.functional as F

LSTM_DROPOUT = 0.3


def _lstm_pointwise(gates: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """LSTM cell update from pre-activation gates (B, 4H) in PyTorch's order i, f, g, o."""
    i, f, g, o = gates.chunk(4, dim=1)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


def _store_transposed(rnn: nn.LSTM) -> None:
    """Keep each LSTM weight matrix (4H, in) in column-major memory (a transposed view of an
    (in, 4H) block). Shapes, values and state-dict keys are unchanged, and ``load_state_dict`` /
    ``.to()`` keep the layout; but ``x @ W.t()`` then reads W row by row, which MKL runs about
    25 % faster for the one-frame (matrix-vector) products of the autoregressive loops.
    """
    for name in rnn._flat_weights_names:
        if name.startswith("weight"):
            weight = getattr(rnn, name)
            block = torch.empty(weight.shape[1], weight.shape[0], dtype=weight.dtype, device=weight.device)
            setattr(rnn, name, nn.Parameter(block.t().copy_(weight.detach())))


class NeuralInitialization(nn.Module):
    """MLP that maps an initial-state vector to the LSTM's (h0, c0).

    Widths ``in → H → H·L → 2·H·L``; the output is viewed as (B, 2, L, H) and permuted to
    (2, L, B, H): index 0 is h0, index 1 is c0.
    """

    def __init__(self, in_dim: int, hid_dim: int, n_layers: int):
        super().__init__()
        self.n_layers = n_layers
        self.linear1 = nn.Linear(in_dim, hid_dim)
        self.linear2 = nn.Linear(hid_dim, hid_dim * n_layers)
        self.linear3 = nn.Linear(hid_dim * n_layers, hid_dim * n_layers * 2)
        self.relu1 = nn.ReLU()
        self.relu2 = nn.ReLU()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, 1, in) → (h0, c0), each (L, B, H)."""
        b = x.shape[0]
        out = self.linear3(self.relu2(self.linear2(self.relu1(self.linear1(x)))))
        out = out.view(b, 2, self.n_layers, -1).permute(1, 2, 0, 3).contiguous()
        return out[0], out[1]


class Regressor(nn.Module):
    """Uni-directional multi-layer LSTM (``rnn``) plus one linear head per output (``declayer<i>``).

    The LSTM input is ``[features ‖ fed-back inputs]`` in that order.
    """

    def __init__(self, in_dim: int, hid_dim: int, out_dims: list[int], init_dim: int, n_layers: int):
        super().__init__()
        self.out_dims = tuple(out_dims)
        self.rnn = nn.LSTM(in_dim + init_dim, hid_dim, n_layers, bidirectional=False,
                           batch_first=True, dropout=LSTM_DROPOUT)
        _store_transposed(self.rnn)
        for i, out_dim in enumerate(out_dims):
            setattr(self, f"declayer{i}", nn.Linear(hid_dim, out_dim))

    def head(self, i: int) -> nn.Linear:
        return getattr(self, f"declayer{i}")

    def forward(self, x: torch.Tensor, inits: list[torch.Tensor], state=None):
        """Whole-sequence call: x (B, F, in), inits [(B, F, d_i)] → ([heads (B, F, out_i)], h (B, F, H), state)."""
        out, state = self.rnn(torch.cat([x, *inits], dim=-1), state)
        return [self.head(i)(out) for i in range(len(self.out_dims))], out, state

    def run_autoregressive(self, known: torch.Tensor, fb_slice: slice, fb0: torch.Tensor,
                           feedback_head: int, state: tuple[torch.Tensor, torch.Tensor] | None = None,
                           fused_first_layer: bool | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the LSTM frame by frame, feeding head ``feedback_head``'s output back.

        known:   (B, F, in) full layer-0 input with the fed-back columns ``fb_slice`` set to 0
        fb0:     (B, n_fb) fed-back input of step 0 (the initial prediction)
        state:   (h0, c0), each (L, B, H), or None for zeros
        fused_first_layer: one ``torch.lstm_cell`` call for layer 0 (default on CPU) or explicit
                 gate arithmetic (default elsewhere); both compute the same values
        Returns  (hidden (B, F, H) top-layer outputs, fed (B, F, n_fb) the fed-back predictions).
        """
        rnn = self.rnn
        n_layers, hid = rnn.num_layers, rnn.hidden_size
        b, f = known.shape[:2]
        if state is None:
            zeros = known.new_zeros(n_layers, b, hid)
            state = (zeros, zeros)
        hs = list(state[0].unbind(0))
        cs = list(state[1].unbind(0))
        w_ih0 = rnn.weight_ih_l0
        w_fb = w_ih0[:, fb_slice].t().contiguous().t()  # same column-major layout as the others
        # Input projection of the non-fed-back columns for every frame: (F, B, 4H).
        pre = torch.matmul(known, w_ih0.t()).add_(rnn.bias_ih_l0).transpose(0, 1).contiguous()
        layers = [(getattr(rnn, f"weight_ih_l{k}"), getattr(rnn, f"weight_hh_l{k}"),
                   getattr(rnn, f"bias_ih_l{k}"), getattr(rnn, f"bias_hh_l{k}")) for k in range(1, n_layers)]
        w_hh0, b_hh0 = rnn.weight_hh_l0, rnn.bias_hh_l0
        head = self.head(feedback_head)
        w_head, b_head = head.weight, head.bias
        fb = fb0
        hidden, fed = [], []
        fused = known.device.type == "cpu" if fused_first_layer is None else fused_first_layer
        for t in range(f):
            if fused:  # CPU's lstm_cell accepts the per-row (B, 4H) precomputed projection as b_ih
                h, c = torch.lstm_cell(fb, (hs[0], cs[0]), w_fb, w_hh0, pre[t], b_hh0)
            else:  # CUDA's fused cell wants a 1-D bias: form the gates explicitly
                h, c = _lstm_pointwise(torch.addmm(pre[t], fb, w_fb.t()).addmm_(hs[0], w_hh0.t()).add_(b_hh0), cs[0])
            hs[0], cs[0] = h, c
            for k, (w_ih, w_hh, b_ih, b_hh) in enumerate(layers, start=1):
                h, c = torch.lstm_cell(h, (hs[k], cs[k]), w_ih, w_hh, b_ih, b_hh)
                hs[k], cs[k] = h, c
            fb = F.linear(h, w_head, b_head)
            hidden.append(h)
            fed.append(fb)
        return torch.stack(hidden, dim=1), torch.stack(fed, dim=1)


class MotionEncoder(nn.Module):
    """2D keypoints (B, F, 37) → 3D keypoints (B, F, 17, 3) and motion context (B, F, 512 + 51)."""

    def __init__(self, in_dim: int = 37, d_embed: int = 512, pose_dr: float = 0.15,
                 n_layers: int = 3, n_joints: int = 17):
        super().__init__()
        self.n_joints = n_joints
        self.embed_layer = nn.Linear(in_dim, d_embed)
        self.pos_drop = nn.Dropout(pose_dr)
        self.neural_init = NeuralInitialization(n_joints * 3 + in_dim, d_embed, n_layers)
        self.regressor = Regressor(d_embed, d_embed, [n_joints * 3], n_joints * 3, n_layers)

    def forward(self, x: torch.Tensor, init: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, F, 37) masked keypoints, init (B, 1, 88) → kp3d (B, F, 17, 3), context (B, F, 563)."""
        b, f = x.shape[:2]
        n3 = self.n_joints * 3
        embed = self.embed_layer(x.reshape(b, f, -1))
        known = torch.cat((embed, embed.new_zeros(b, f, n3)), dim=-1)
        d_embed = embed.shape[-1]
        hidden, kp3d = self.regressor.run_autoregressive(
            known, slice(d_embed, d_embed + n3), init[:, 0, :n3], 0, self.neural_init(init))
        context = torch.cat((hidden, kp3d), dim=-1)
        return kp3d.view(b, f, -1, 3), context


class TrajectoryDecoder(nn.Module):
    """Context → world root orientation (6D, y-down) and ego-frame root velocity, per frame."""

    def __init__(self, d_embed: int = 563, n_layers: int = 3):
        super().__init__()
        self.regressor = Regressor(d_embed, d_embed, [3, 6], 12, n_layers)

    def forward(self, context: torch.Tensor, init_root: torch.Tensor, cam_angvel: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """context (B, F, 563), init_root (B, 1, 6), cam_angvel (B, ≥F, 6) read by position t
        → root (B, F+1, 6) with init_root first, velocity (B, F, 3)."""
        b, f, d = context.shape
        angvel = cam_angvel[:, :f].to(context.dtype)
        known = torch.cat((context, context.new_zeros(b, f, 6), angvel), dim=-1)
        hidden, root = self.regressor.run_autoregressive(known, slice(d, d + 6), init_root[:, 0], 1)
        vel = self.regressor.declayer0(hidden)
        return torch.cat((init_root[:, :1], root), dim=1), vel


class Integrator(nn.Module):
    """Fuses image features into the motion context, with a conditional residual (spec §2.3 step 4)."""

    def __init__(self, in_channel: int = 1587, out_channel: int = 563, hid_channel: int = 1024):
        super().__init__()
        self.layer1 = nn.Linear(in_channel, hid_channel)
        self.relu1 = nn.ReLU()
        self.dr1 = nn.Dropout(0.1)
        self.layer2 = nn.Linear(hid_channel, hid_channel)
        self.relu2 = nn.ReLU()
        self.dr2 = nn.Dropout(0.1)
        self.layer3 = nn.Linear(hid_channel, out_channel)

    def forward(self, x: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        """x (B, F, 563), feat (B, F, d_feat) → (B, F, 563).

        The residual ``x`` is added only for batch elements whose features hold no exact zero
        anywhere in the sequence (the official test).
        """
        has_residual = (feat != 0).all(dim=-1).all(dim=-1)
        out = self.layer1(torch.cat((x, feat.to(x.dtype)), dim=-1))
        out = self.layer3(self.relu2(self.layer2(self.relu1(out))))
        return out + x * has_residual.to(x.dtype)[:, None, None]


class MotionDecoder(nn.Module):
    """Context → SMPL pose (24 × 6D), betas (10), weak-perspective cam (3), contact (4) per frame."""

    def __init__(self, d_embed: int = 563, n_layers: int = 3, main_joints: tuple[int, ...] = ()):
        super().__init__()
        self.n_pose = 24
        self.main_joints = tuple(main_joints)
        self.neural_init = NeuralInitialization(len(self.main_joints) * 6, d_embed, n_layers)
        self.regressor = Regressor(d_embed, d_embed, [self.n_pose * 6, 10, 3, 4], self.n_pose * 6, n_layers)

    def forward(self, context: torch.Tensor, init: torch.Tensor):
        """context (B, F, 563), init (B, 1, 24, 6) → pose (B, F, 144), betas (B, F, 10),
        cam (B, F, 3), contact (B, F, 4)."""
        b, f, d = context.shape
        state = self.neural_init(init[:, :, list(self.main_joints)].reshape(b, 1, -1))
        n_pose = self.n_pose * 6
        known = torch.cat((context, context.new_zeros(b, f, n_pose)), dim=-1)
        hidden, pose = self.regressor.run_autoregressive(
            known, slice(d, d + n_pose), init.reshape(b, -1), 0, state)
        reg = self.regressor
        return pose, reg.declayer1(hidden), reg.declayer2(hidden), reg.declayer3(hidden)


class TrajectoryRefiner(nn.Module):
    """Sequence-level LSTM (2 layers, zero initial state) giving root-orientation and velocity residuals."""

    def __init__(self, d_embed: int = 563, d_hidden: int = 512, n_layers: int = 2):
        super().__init__()
        self.refiner = Regressor(d_embed + 12, d_hidden, [6, 3], 9, n_layers)

    def forward(self, features: torch.Tensor, root: torch.Tensor, vel: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """features (B, F, 575) = [context ‖ weighted foot velocities], root (B, F, 6) Γ0 of frames
        0..F-1, vel (B, F, 3) reset velocity → (delta_root (B, F, 6), delta_vel (B, F, 3))."""
        (delta_root, delta_vel), _, _ = self.refiner(features, [root, vel])
        return delta_root, delta_vel
