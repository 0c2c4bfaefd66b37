"""torch, the optional ``[mlp]`` extra: whether it is installed, and one clear error when not.

Only the MLP learner variant (``LearnerConfig.method = 'mlp_adam'``, preset ``mlp``) trains with
torch; every other learner, the MPC, the daemon, the simulator, replay and the benchmarks run
without it.
"""

from __future__ import annotations

import importlib.util

from pmpc_offboard.errors import ConfigError

#: What a user who asks for the MLP without torch is told (the install steps of the README).
MLP_NEEDS_TORCH = (
    "the MLP learner (method 'mlp_adam', preset 'mlp') needs torch, the optional [mlp] extra: "
    "install the CPU build first (pip install torch==2.13.0, or from PyTorch's CPU wheel index "
    "https://download.pytorch.org/whl/cpu), then pip install -e '.[mlp]'"
)


def torch_available() -> bool:
    """Return True when torch can be imported (checked without importing it: that takes seconds)."""
    try:
        return importlib.util.find_spec("torch") is not None
    except (ImportError, ValueError):  # a broken or blocked installation counts as absent
        return False


def require_torch() -> None:
    """Raise ConfigError naming the ``[mlp]`` extra unless torch can be imported."""
    if not torch_available():
        raise ConfigError(MLP_NEEDS_TORCH)
