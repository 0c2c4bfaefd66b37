"""pmpc-offboard: PX4/MAVLink offboard control with the NN-based Parallel MPC of Qi et al. 2023."""

import os as _os

# Before numpy loads (every entry point imports this package first: the CLI, ``python -m
# pmpc_offboard.service``, the controller process, tools/): one BLAS thread per process. The
# learner's least-squares fits are small; OpenBLAS's thread pool fighting the control loop for
# the cores made them 13x slower (measured). An explicit setting in the environment wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_os.environ.setdefault("OMP_NUM_THREADS", "1")

__version__ = "0.1.0"
