"""Cell functions for runner tests (module level: the pool's workers import them by name).

They stand in for the reproduce harness where a test is about the runner, not the flight: each
takes a file path first (bound with functools.partial) and appends one line to it before doing
anything, so a test counts executions independently of the runner's own journal.
"""

import time

from pmpc_offboard.campaign.cells import run_cell


def _count(path, cfg):
    with open(path, "a") as fh:
        fh.write(f"{cfg.controllers[0]} {cfg.seed}\n")


def fake_summary(cfg):
    """A summary whose figures are a function of the seed."""
    return {"rmse_m": {"full": 0.1 + cfg.seed, "pre_change": 0.1,
                       "post_change": 0.2 * (1 + cfg.seed)},
            "max_err_m": 0.5, "convergence_time_s": 1.0,
            "recovery_time_s": {"change": None, "disturbance": 0.5}}


def fails_on_seed_1_hangs_on_seed_2(path, cfg):
    _count(path, cfg)
    if cfg.seed == 1:
        raise RuntimeError("solver exploded on purpose")
    if cfg.seed == 2:
        while True:  # stuck in Python: the cell time limit must end it
            time.sleep(0.01)
    return fake_summary(cfg)


def counted_run_cell(path, cfg):
    _count(path, cfg)
    return run_cell(cfg)
