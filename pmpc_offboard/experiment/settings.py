"""What the reproduction's named settings mean: constraint limits, MPC weights, plant model.

``ExperimentConfig`` names them (``limits``, ``weights``, ``plant``) so that a campaign can sweep
them; this module turns each name into the configuration it stands for.

Limits (the MPC's soft constraints (24)–(25) on NED velocity and Euler rates):

- ``paper``: Sec. 4 — |v| ≤ 1 m/s on each axis, |η̇| ≤ π/15 rad/s on each Euler rate;
- ``airframe``: what the simulated vehicle is configured to fly, from the PX4 parameters of its
  autopilot (``sim_bridge.core.autopilot.params.AutopilotParams``): horizontal speed
  ``MPC_XY_VEL_MAX``, climb ``MPC_Z_VEL_MAX_UP`` and descent ``MPC_Z_VEL_MAX_DN``, roll/pitch rate
  ``MC_ROLLRATE_MAX``/``MC_PITCHRATE_MAX``, yaw rate ``MC_YAWRATE_MAX`` (3 m/s, 2 m/s up,
  1.5 m/s down, 220°/s, 220°/s, 100°/s by default). The paper's limits bound trajectories
  faster than 1 m/s (the 2 m/s circle and figure-8) before any learning can matter.

Weights (the cost (20)–(21)):

- ``product``: ``mpc_config.DEFAULT_*``: tracking R = diag(10, 10, 50 on position,
  2 on velocity, 0.1 roll/pitch, 1 yaw, 0.1 on Euler rates), input Q = I on (u − u_trim)/σ,
  input-rate weight 10·I on (u_k − u_{k−1})/σ, and the LQR cost-to-go as terminal cost;
- ``paper``: eq. (26) read with eq. (20)'s roles, Γ = UᵀQU + eᵀRe: Q = 10·I on the input,
  R = I on the tracking error of every state, no input-rate term, and the last stage weighed
  like the others (eq. (21) has no terminal cost). The input term stays on (u − u_trim)/σ (a
  penalty on U itself would penalise the thrust that holds the vehicle up).

Plant (the simulator's physics, ``sim_bridge.core.airframe.Effects``):

- ``full``: eq. (1) plus what it leaves out (motor lag, body drag, blade flapping, hub force,
  the exact rigid-body and gyroscopic terms) — ``Effects.all()``;
- ``paper``: eq. (1) only, rotor speeds in the paper's [110, 860] rad/s — ``Effects.paper()``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Final

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.errors import ConfigError
from sim_bridge.core.airframe import PLANTS, Effects
from sim_bridge.core.autopilot.params import AutopilotParams

LIMITS: Final = ("paper", "airframe")
WEIGHTS: Final = ("product", "paper")
__all__ = ["LIMITS", "PLANTS", "WEIGHTS", "plant_effects", "with_limits", "with_weights"]


def _check(kind: str, name: str, choices: tuple[str, ...]) -> None:
    if name not in choices:
        raise ConfigError(f"{kind}: unknown {name!r}; choose from {', '.join(choices)}")


def with_limits(mpc: MPCConfig, name: str, params: AutopilotParams | None = None) -> MPCConfig:
    """Return ``mpc`` with the velocity and Euler-rate limits called ``name`` (module docstring).

    ``params``: the autopilot whose limits 'airframe' reads (default ``AutopilotParams()``, the
    simulator's).
    """
    _check("limits", name, LIMITS)
    if name == "paper":
        rate = math.pi / 15
        return replace(mpc, velocity_min_m_s=(-1.0,) * 3, velocity_max_m_s=(1.0,) * 3,
                       euler_rate_min_rad_s=(-rate,) * 3, euler_rate_max_rad_s=(rate,) * 3)
    p = params if params is not None else AutopilotParams()
    xy = p.MPC_XY_VEL_MAX
    rates = tuple(math.radians(v) for v in (p.MC_ROLLRATE_MAX, p.MC_PITCHRATE_MAX,
                                            p.MC_YAWRATE_MAX))
    return replace(
        mpc,
        velocity_min_m_s=(-xy, -xy, -p.MPC_Z_VEL_MAX_UP),  # NED: climbing is negative z rate
        velocity_max_m_s=(xy, xy, p.MPC_Z_VEL_MAX_DN),
        euler_rate_min_rad_s=tuple(-r for r in rates),
        euler_rate_max_rad_s=rates,
    )


def with_weights(mpc: MPCConfig, name: str) -> MPCConfig:
    """Return ``mpc`` with the cost weights called ``name`` (module docstring)."""
    _check("weights", name, WEIGHTS)
    if name == "product":
        return mpc
    return replace(mpc, state_weights=(1.0,) * 12, input_weights=(10.0,) * 4,
                   input_rate_weights=(0.0,) * 4, terminal_cost="scaled",
                   terminal_weight_scale=1.0)


def plant_effects(name: str) -> Effects:
    """Return the simulator's effects for the plant called ``name`` (module docstring)."""
    return Effects.named(name)
