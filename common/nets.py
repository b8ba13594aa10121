"""Networks of the learning core: squashed-Gaussian actor, twin critics, discriminator.

All networks work in the *normalised* action space [-1, 1]^act_dim (the actor is tanh-squashed);
environments with other bounds rescale at the edge (see `common/pendulum_check.py`).

- `Actor(obs) -> (mean, log_std)`; `Actor.sample(obs, eps)` gives a reparameterised tanh action and
  its log-probability; `Actor.deterministic(obs)` gives tanh(mean), the action used by the BC term.
- `TwinCritic(obs, act) -> [2, B]`: both Q-functions as one ensembled MLP whose weights have shape
  [2, in, out] (applied with `torch.baddbmm` in the autograd path).
- `Discriminator(obs, act) -> [B]` logits; sigmoid(logit) is the probability that the action is human.

All three are built on `DenseStack`, n independent ReLU MLPs with weights [n, in, out]. Besides the
ordinary autograd `forward`, a stack can be run by hand with `StackRunner`: forward and backward
written as explicit matmuls into preallocated buffers, with no autograd graph and no allocation
per step. `common.learner` uses the runners for its gradient steps (the per-op cost of autograd
and of fresh activation buffers dominates on a small CPU); the autograd path stays the reference,
and the tests check that both give the same gradients.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
import torch.nn.functional as F

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
LN_EPS = 1e-5  # the variance floor of DenseStack's layer norm (torch's default)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)


def squashed_gaussian(mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor,
                      std: torch.Tensor | None = None):
    """Reparameterised tanh-Gaussian sample a = tanh(mean + std * eps) and log pi(a|s), shape [B].

    log pi(a|s) = sum_i [N(u_i; mean_i, std_i) log-density] - sum_i log(1 - tanh(u_i)^2), where the
    tanh correction uses the stable identity log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)).
    `std` may be passed if exp(log_std) is already at hand.
    """
    u = torch.addcmul(mean, log_std.exp() if std is None else std, eps)
    action = torch.tanh(u)
    # Σ_i [−½ε_i² − log σ_i − ½log 2π − 2(log 2 − u_i − softplus(−2u_i))], grouped to cut tensor ops.
    per_dim = (u + F.softplus(-2.0 * u)).mul_(2.0).sub_(log_std).addcmul_(eps, eps, value=-0.5)
    log_prob = per_dim.sum(-1) - eps.shape[-1] * (_HALF_LOG_2PI + 2.0 * _LOG_2)
    return action, log_prob


class EnsembleLinear(nn.Module):
    """`n` independent linear layers: weight [n, in, out], bias [n, 1, out].

    Initialised like `nn.Linear` (uniform in +-1/sqrt(in) for weight and bias), member by member.
    """

    def __init__(self, n: int, in_dim: int, out_dim: int):
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [n, B, in] -> [n, B, out]."""
        return torch.baddbmm(self.bias, x, self.weight)


class DenseStack(nn.Module):
    """`n` independent MLPs in_dim -> hidden... -> out_dim with ReLUs between layers.

    layer_norm: each hidden layer's pre-activation is normalised over its width (LayerNorm without
    a learned scale or shift, ε = LN_EPS) before the ReLU, as RLPD's critics (Ball et al. 2023): the
    features stay on the unit scale, which bounds how far Q can extrapolate to unseen actions.
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], out_dim: int, n: int = 1, layer_norm: bool = False):
        super().__init__()
        self.n, self.in_dim, self.out_dim, self.hidden = n, in_dim, out_dim, tuple(hidden)
        self.layer_norm = bool(layer_norm)
        dims = [in_dim, *hidden, out_dim]
        self.layers = nn.ModuleList(EnsembleLinear(n, i, o) for i, o in zip(dims[:-1], dims[1:]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, in] (shared by all members) -> [n, B, out]."""
        last = len(self.layers) - 1
        if self.n == 1 and not self.layer_norm:  # plain addmm: cheaper than a batch of one
            for i, layer in enumerate(self.layers):
                x = torch.addmm(layer.bias[0], x, layer.weight[0])
                if i < last:
                    x = torch.relu_(x)
            return x.unsqueeze(0)
        x = x.unsqueeze(0).expand(self.n, -1, -1)
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                if self.layer_norm:
                    x = F.layer_norm(x, (x.shape[-1],), eps=LN_EPS)
                x = torch.relu_(x)
        return x


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy pi(a|s); log-std clamped to [LOG_STD_MIN, LOG_STD_MAX]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        # One output layer for [mean | log_std] keeps it to one matmul.
        self.net = DenseStack(obs_dim, hidden, 2 * act_dim)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(obs)[0].chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor, eps: torch.Tensor):
        """(action, log_prob, mean) for standard-normal noise `eps` of shape [B, act_dim]."""
        mean, log_std = self(obs)
        action, log_prob = squashed_gaussian(mean, log_std, eps)
        return action, log_prob, mean

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """pi(s) = tanh(mean(s)), the deterministic action (used for evaluation and the BC term)."""
        return torch.tanh(self(obs)[0])


class TwinCritic(nn.Module):
    """Q_1, Q_2 as one ensemble of `n` MLPs on [obs, act]; forward returns [n, B]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256), n: int = 2,
                 layer_norm: bool = False):
        super().__init__()
        self.n = n
        self.net = DenseStack(obs_dim + act_dim, hidden, 1, n, layer_norm=layer_norm)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)


class Discriminator(nn.Module):
    """D(s, a) -> logit; sigmoid(logit) is the predicted probability that `a` is a human action."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.net = DenseStack(obs_dim + act_dim, hidden, 1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1))[0].squeeze(-1)


def polyak_update(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor], tau: float) -> None:
    """target <- tau * source + (1 - tau) * target, in place, one fused foreach call."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target), list(source), tau)


# --- Hand-written forward/backward ---


def attach_grads(module: nn.Module) -> None:
    """Give every parameter a persistent zero `.grad` buffer that the runners write into."""
    for p in module.parameters():
        if p.grad is None:
            p.grad = torch.zeros_like(p)


class StackRunner:
    """Forward/backward of all members of a `DenseStack` at a fixed batch size, by hand.

    `forward(x)` keeps each layer's output (after ReLU) in its own [n, B, width] buffer;
    `backward(g)` then propagates g = dL/d(output) [n, B, out] back through the same call, writing
    weight gradients straight into the parameters' persistent `.grad` buffers (see `attach_grads`)
    and/or returning dL/dx [B, in] summed over the members. Buffers are reused on every call: a
    second `forward` overwrites what the first one kept. Weight views are taken once; they stay
    valid because optimisers and `load_state_dict` update parameters in place.
    """

    def __init__(self, stack: DenseStack, batch: int, buffers: "StackRunner | None" = None):
        self.stack, self.n = stack, stack.n
        self.ln = stack.layer_norm
        self._single = self.n == 1 and not self.ln  # a single MLP without layer norm runs as plain mm/addmm
        self.W = [layer.weight.detach() for layer in stack.layers]  # [n, in, out]
        self.WT = [w.transpose(1, 2) for w in self.W]
        self.b = [layer.bias.detach() for layer in stack.layers]  # [n, 1, out]
        if buffers is not None:  # share activation buffers with another runner of the same shapes
            self.acts, self.gin, self.gx = buffers.acts, buffers.gin, buffers.gx
            self.zn, self.rstd = buffers.zn, buffers.rstd
        else:
            device = self.W[0].device
            self.acts = [torch.empty(self.n, batch, layer.out_dim, device=device) for layer in stack.layers]
            self.gin = [torch.empty(self.n, batch, layer.in_dim, device=device) for layer in stack.layers]
            self.gx = torch.empty(batch, stack.in_dim, device=device)
            hidden = stack.layers[:-1] if self.ln else []  # layer norm: normalised pre-activations, 1/σ
            self.zn = [torch.empty(self.n, batch, layer.out_dim, device=device) for layer in hidden]
            self.rstd = [torch.empty(self.n, batch, 1, device=device) for layer in hidden]
        self.x: torch.Tensor | None = None
        self._grads: list[tuple[torch.Tensor, torch.Tensor]] | None = None  # (dW, db) buffers, see `_grad_buffers`
        self._view_cache: dict = {}  # rows -> views of the buffers (see `_views`)
        self._outer = [layer.out_dim == 1 for layer in stack.layers]  # layers whose input gradient is an outer product
        # per member k: (last layer's weight column, transposed weights, activations), for input_grad_routed
        self._members = [(self.W[-1][k][:, 0], [wt[k] for wt in self.WT], [a[k] for a in self.acts])
                         for k in range(self.n)]
        if self._single:  # 2-D views taken once: a single MLP runs as plain mm/addmm
            self.W1, self.WT1 = [w[0] for w in self.W], [w[0] for w in self.WT]
            self.b1 = [b[0, 0] for b in self.b]
            self.acts1, self.gin1 = [a[0] for a in self.acts], [g[0] for g in self.gin]
            self.x1: torch.Tensor | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Outputs [n, B, out] of the members for a shared input x [B, in] (kept for `backward`)."""
        if self._single:
            return self._forward1(x)
        self.x = h = x.unsqueeze(0).expand(self.n, -1, -1)
        last = len(self.W) - 1
        for i in range(last + 1):
            out = self.acts[i]
            torch.baddbmm(self.b[i], h, self.W[i], out=out)
            if i < last:
                if self.ln:
                    zn, _, rstd = torch.native_layer_norm(out, (out.shape[-1],), None, None, LN_EPS)
                    self.zn[i].copy_(zn)
                    self.rstd[i].copy_(rstd)
                    torch.clamp(zn, min=0.0, out=out)
                else:
                    out.clamp_(min=0.0)
            h = out
        return h

    def backward(self, g: torch.Tensor, weight_grads: bool = True, input_grad: bool = False,
                 accumulate: bool = False, rows: slice | None = None) -> torch.Tensor | None:
        """Back-propagate g = dL/d(output) [n, B, out] through the last `forward`.

        weight_grads: write (or, with accumulate, add) dL/dW, dL/db into the parameters' `.grad`.
        input_grad: also return dL/dx [B, in], summed over members (a reused buffer).
        rows: back-propagate through these batch rows of the forward only (g has that many rows);
        the loss is taken not to depend on the other rows.
        """
        if self._single:
            return self._backward1(g[0], weight_grads, input_grad, accumulate, rows)
        grads = self._grad_buffers() if weight_grads else None
        h, h_t, gin, gx = self._views(rows)
        for i in range(len(self.W) - 1, -1, -1):
            if weight_grads:
                hT = h_t[i] if i > 0 else self._rows_of(self.x, rows).transpose(1, 2)
                gW, gb = grads[i]
                if accumulate:
                    gW.baddbmm_(hT, g)
                    gb.add_(g.sum(1, keepdim=True))
                else:
                    torch.bmm(hT, g, out=gW)
                    torch.sum(g, 1, keepdim=True, out=gb)
            if i == 0 and not input_grad:
                return None
            gi = gin[i]
            if self._outer[i]:  # a width-1 output: an outer product, one rounded multiply per element as in bmm
                torch.mul(g, self.WT[i], out=gi)
            else:
                torch.bmm(g, self.WT[i], out=gi)
            if i > 0:  # through the ReLU that produced h_in: zero where it was inactive (in place)
                torch.ops.aten.threshold_backward.grad_input(gi, h[i], 0.0, grad_input=gi)
                if self.ln:  # and the layer norm before it
                    _layer_norm_backward_(gi, self._rows_of(self.zn[i - 1], rows), self._rows_of(self.rstd[i - 1], rows))
            g = gi
        return torch.sum(g, 0, out=gx)

    def _rows_of(self, t: torch.Tensor, rows: slice | None) -> torch.Tensor:
        """t restricted to the batch rows `rows` (dim 1 of a stacked [n, B, .], dim 0 of a 2-D [B, .])."""
        if rows is None:
            return t
        return t[rows] if t.dim() == 2 else t[:, rows]

    def _views(self, rows: slice | None):
        """(inputs of each layer, their transposes, input-gradient buffers, dL/dx buffer) restricted to
        `rows`; index 0 of the first two is None (layer 0's input is the last `forward`'s x). Views of
        the persistent buffers, made once per rows and reused: slicing on every call costs ~20 tensor
        ops per backward."""
        key = None if rows is None else (rows.start, rows.stop, rows.step)
        views = self._view_cache.get(key)
        if views is None:
            acts, gin = (self.acts1, self.gin1) if self._single else (self.acts, self.gin)
            h = [None] + [self._rows_of(a, rows) for a in acts[:-1]]
            h_t = [None] + [t.t() if t.dim() == 2 else t.transpose(1, 2) for t in h[1:]]
            views = (h, h_t, [self._rows_of(gi, rows) for gi in gin], self._rows_of(self.gx, rows))
            self._view_cache[key] = views
        return views

    def _grad_buffers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Each layer's persistent (weight.grad, bias.grad), looked up once (see `attach_grads`); for a
        single member their 2-D views [in, out] and [out]."""
        if self._grads is None:
            layers = self.stack.layers
            if any(layer.weight.grad is None or layer.bias.grad is None for layer in layers):
                raise RuntimeError("StackRunner.backward with weight_grads needs attach_grads(module) first")
            if self._single:
                self._grads = [(layer.weight.grad[0], layer.bias.grad[0, 0]) for layer in layers]
            else:
                self._grads = [(layer.weight.grad, layer.bias.grad) for layer in layers]
        return self._grads

    def _forward1(self, x: torch.Tensor) -> torch.Tensor:
        """`forward` of a single member, on 2-D views."""
        self.x1 = h = x
        last = len(self.W1) - 1
        for i in range(last + 1):
            out = self.acts1[i]
            torch.addmm(self.b1[i], h, self.W1[i], out=out)
            if i < last:
                out.clamp_(min=0.0)
            h = out
        return self.acts[-1]

    def _backward1(self, g, weight_grads, input_grad, accumulate, rows):
        """`backward` of a single member, on 2-D views; g is [B, out]."""
        grads = self._grad_buffers() if weight_grads else None
        h, h_t, gin, _ = self._views(rows)
        for i in range(len(self.W1) - 1, -1, -1):
            if weight_grads:
                hT = h_t[i] if i > 0 else self._rows_of(self.x1, rows).t()
                gW, gb = grads[i]
                if accumulate:
                    gW.addmm_(hT, g)
                    gb.add_(g.sum(0))
                else:
                    torch.mm(hT, g, out=gW)
                    torch.sum(g, 0, out=gb)
            if i == 0 and not input_grad:
                return None
            gi = gin[i]
            if self._outer[i]:  # a width-1 output: an outer product, one rounded multiply per element as in mm
                torch.mul(g, self.WT1[i], out=gi)
            else:
                torch.mm(g, self.WT1[i], out=gi)
            if i > 0:
                torch.ops.aten.threshold_backward.grad_input(gi, h[i], 0.0, grad_input=gi)
            g = gi
        return g

    def input_grad_routed(self, which: torch.Tensor, scale: float) -> torch.Tensor:
        """dL/dx [B, in] for L = scale · Σ_b out[which_b, b, 0] (an output width of 1).

        This is the actor-loss gradient through min_i Q_i: each sample's gradient flows through the
        one member `which` picks, so each member is back-propagated over its own rows only, which
        halves the big matmuls against a full `backward` of both twins.
        """
        gx, last = self.gx, len(self.W) - 1
        for k, (w_last, WT, acts) in enumerate(self._members):
            rows = (which == k).nonzero().squeeze(1)
            if rows.numel() == 0:
                continue
            g = None
            for i in range(last, -1, -1):
                h_in = acts[i - 1].index_select(0, rows) if i > 0 else None
                if i == last:  # d(scale·out)/d(h_in) = scale·w_last, the same row for every sample
                    w = (w_last * scale).expand(len(rows), -1)
                    g = torch.ops.aten.threshold_backward(w, h_in, 0.0) if h_in is not None else w.clone()
                else:
                    g = torch.mm(g, WT[i])
                    if h_in is not None:
                        torch.ops.aten.threshold_backward.grad_input(g, h_in, 0.0, grad_input=g)
                if h_in is not None and self.ln:
                    _layer_norm_backward_(g, self.zn[i - 1][k].index_select(0, rows),
                                          self.rstd[i - 1][k].index_select(0, rows))
            gx.index_copy_(0, rows, g)
        return gx


def _layer_norm_backward_(g: torch.Tensor, zn: torch.Tensor, rstd: torch.Tensor) -> torch.Tensor:
    """In place: g = dL/dzn of zn = (z − mean z)·rstd (no affine) becomes dL/dz,
    rstd·(g − mean g − zn·mean(g·zn)), means over the last (feature) dimension."""
    m2 = (g * zn).mean(-1, keepdim=True)
    g.sub_(g.mean(-1, keepdim=True)).sub_(zn * m2).mul_(rstd)
    return g
