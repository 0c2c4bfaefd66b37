"""The ``mlp_adam`` learner: a tanh MLP trained with Adam in torch, and its numpy copy.

torch (the optional ``[mlp]`` extra) is imported only when an MLP is trained (it takes seconds
to load and is needed by no other learner). Training runs in float64 with
``torch.set_num_threads(1)`` for the duration of the fit (restored afterwards): bitwise
reproducible, and it leaves the other core to the control loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.learning_law import training_error
from pmpc_offboard.algorithm.optional_torch import require_torch

if TYPE_CHECKING:
    import torch

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MlpNet:
    """Tanh MLP ŷ = W_L tanh(… tanh(W_1 z + b_1) …) + b_L (float64 numpy copy of the torch net)."""

    weights: tuple[FloatArray, ...]
    biases: tuple[FloatArray, ...]

    def forward(self, zn: FloatArray) -> FloatArray:
        """Return ŷ (B, ny) for normalised features ``zn`` (B, nz)."""
        h = zn
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = np.tanh(h @ w.T + b)
        return np.asarray(h @ self.weights[-1].T + self.biases[-1])

    def jacobian(self, zn: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (ŷ (B, ny), dŷ/dz (B, ny, nz)), reverse mode: one 2-D product per layer."""
        acts = []
        h = zn
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = np.tanh(h @ w.T + b)
            acts.append(h)
        w_last = self.weights[-1]
        y = h @ w_last.T + self.biases[-1]
        bsz, ny = zn.shape[0], w_last.shape[0]
        jac = np.broadcast_to(w_last, (bsz, *w_last.shape))
        for w, a in zip(reversed(self.weights[:-1]), reversed(acts), strict=True):
            jac = ((jac * (1.0 - a * a)[:, None, :]).reshape(bsz * ny, -1) @ w).reshape(bsz, ny, -1)
        return np.asarray(y), np.asarray(jac)


@dataclass
class MlpState:
    """The torch network, its optimiser and the generator of its minibatches (kept across fits)."""

    net: torch.nn.Sequential
    opt: torch.optim.Adam
    gen: torch.Generator


def mlp_net_of(state: MlpState) -> MlpNet:
    """Return the numpy copy of the trained network (what a published model holds)."""
    require_torch()
    import torch

    lin = [m for m in state.net if isinstance(m, torch.nn.Linear)]
    return MlpNet(
        tuple(m.weight.detach().numpy().copy() for m in lin),
        tuple(m.bias.detach().numpy().copy() for m in lin),
    )


def train_mlp(
    state: MlpState | None, zn: FloatArray, yn: FloatArray, cfg: LearnerConfig, budget: int
) -> tuple[MlpState, tuple[int, float, float, bool]]:
    """Train every layer with Adam on minibatches; stop test (11) on the parameters.

    ``zn`` (N, nz), ``yn`` (N, ny): normalised features and targets. ``state`` None builds the
    network (``cfg.mlp_hidden`` widths, seeded by ``cfg.seed``). Returns the state and
    (iterations, E_m of eq. 9, the stop-test value, converged).
    """
    require_torch()
    import torch

    prev_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if state is None:
            gen = torch.Generator().manual_seed(cfg.seed)
            layers: list[torch.nn.Module] = []
            width = zn.shape[1]
            for hdim in cfg.mlp_hidden:
                layers += [torch.nn.Linear(width, hdim, dtype=torch.float64), torch.nn.Tanh()]
                width = hdim
            layers.append(torch.nn.Linear(width, yn.shape[1], dtype=torch.float64))
            net = torch.nn.Sequential(*layers)
            with torch.no_grad():
                for m in net:
                    if isinstance(m, torch.nn.Linear):
                        bound = 1.0 / math.sqrt(m.in_features)
                        m.weight.uniform_(-bound, bound, generator=gen)
                        m.bias.uniform_(-bound, bound, generator=gen)
            opt = torch.optim.Adam(net.parameters(), lr=cfg.adam_learning_rate)
            state = MlpState(net, opt, gen)
        st = state
        zt = torch.from_numpy(np.ascontiguousarray(zn))
        yt = torch.from_numpy(np.ascontiguousarray(yn))
        n = zt.shape[0]
        bs = min(cfg.batch_size, n)
        params = list(st.net.parameters())
        stop = math.inf
        converged = False
        it = 0
        for it in range(1, budget + 1):  # noqa: B007 - the count is reported
            idx = torch.randint(0, n, (bs,), generator=st.gen)
            before = torch.cat([q.detach().reshape(-1) for q in params])
            st.opt.zero_grad(set_to_none=True)
            err = st.net(zt[idx]) - yt[idx]
            loss = 0.5 * (err * err).sum(dim=1).mean()
            loss.backward()
            st.opt.step()
            with torch.no_grad():
                after = torch.cat([q.detach().reshape(-1) for q in params])
                dw2 = float(torch.sum((after - before) ** 2))
            stop = dw2 + 2.0 * float(loss.detach())
            if stop <= cfg.zeta:
                converged = True
                break
        with torch.no_grad():
            err_all = (st.net(zt) - yt).numpy()
    finally:
        torch.set_num_threads(prev_threads)
    return state, (it, training_error(err_all), stop, converged)
