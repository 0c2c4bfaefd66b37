"""Shared test settings: one BLAS thread (as the CLI sets) so parallel work does not thrash."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
