"""torch is the optional ``[mlp]`` extra: everything but the MLP learner runs without it.

The tests hide torch the way an interpreter without it sees it: ``sys.modules["torch"] = None``
makes ``import torch`` raise ImportError and ``importlib.util.find_spec`` answer None. Whole
import walks and the CLI run in a child interpreter, so torch may already be loaded here.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.algorithm import optional_torch
from pmpc_offboard.algorithm.artificial_system import ArtificialSystem, LearnerConfig
from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.bench.learning import default_variants, not_run_variants
from pmpc_offboard.bench.scaling import default_methods
from pmpc_offboard.checkpoint import CHECKPOINT_FORMAT, load_checkpoint
from pmpc_offboard.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
_HIDE_TORCH = "import sys; sys.modules['torch'] = None\n"


@pytest.fixture
def no_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "torch", None)


def _child(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _HIDE_TORCH + textwrap.dedent(code), *args],
                          capture_output=True, text=True, timeout=240, cwd=ROOT)


def test_every_module_imports_without_torch() -> None:
    # GIVEN an interpreter without torch WHEN every module of both packages is imported
    # (``__main__`` modules run a command when imported and are left out)
    res = _child("""
        import importlib, pkgutil, pmpc_offboard, sim_bridge
        bad = []
        for pkg in (pmpc_offboard, sim_bridge):
            for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
                if m.name.rsplit(".", 1)[-1] == "__main__":
                    continue
                try:
                    importlib.import_module(m.name)
                except Exception as exc:
                    bad.append(f"{m.name}: {exc!r}")
        print("\\n".join(bad) or "ok")
    """)
    # THEN every one imports
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ok", res.stdout


def test_the_product_learner_fits_without_torch(no_torch: None) -> None:
    # GIVEN no torch and a pool of transitions
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 0.1, (201, 12))
    u = np.column_stack([0.33 + rng.normal(0.0, 0.02, 200), rng.normal(0.0, 0.05, (200, 3))])
    snap = PoolSnapshot.from_sequence(x, u)
    # WHEN the default (least-squares) learner fits it THEN it fits and predicts
    learner = ArtificialSystem(LearnerConfig(target="delta"))
    assert learner.fit(snap).skipped is None
    assert np.all(np.isfinite(learner.model().predict(x[:5], u[:5])))


@pytest.mark.parametrize("make", [lambda: LearnerConfig.preset("mlp"),
                                  lambda: LearnerConfig(method="mlp_adam"),
                                  lambda: LearnerConfig.from_table({"preset": "mlp"})],
                         ids=["preset", "method", "toml-table"])
def test_asking_for_the_mlp_without_torch_names_the_extra(no_torch: None, make) -> None:
    with pytest.raises(ConfigError, match=r"needs torch.*\[mlp\]"):
        make()


def test_an_mlp_checkpoint_without_torch_is_a_config_error_naming_the_file(
    no_torch: None, tmp_path: Path
) -> None:
    # GIVEN a checkpoint written by an MLP learner (the format of checkpoint.py)
    path = tmp_path / "model.npz"
    meta = {"format": CHECKPOINT_FORMAT, "interface": "attitude", "dt_s": 0.02,
            "learner": {"method": "mlp_adam", "target": "delta", "mlp_hidden": [64, 64]},
            "nominal_params": {}, "model_version": 1, "pool_first_seq": 0, "source": None}
    z = np.zeros((20, 12))
    np.savez(path, s=z, u=np.zeros((20, 4)), s_next=z, meta=np.array(json.dumps(meta)))
    # WHEN it is loaded without torch THEN the error names the file and the extra
    with pytest.raises(ConfigError, match=r"model\.npz.*\[mlp\]"):
        load_checkpoint(path)


def test_the_benchmarks_leave_the_mlp_out_without_torch_and_say_so(no_torch: None) -> None:
    variants = default_variants()
    assert "mlp_delta" not in variants and "lstsq_residual" in variants
    assert "[mlp]" in not_run_variants(variants)["mlp_delta"]
    assert default_methods() == ("paper_gd", "lstsq", "rls")


def test_with_torch_the_benchmarks_include_the_mlp() -> None:
    pytest.importorskip("torch")
    assert optional_torch.torch_available()
    assert "mlp_delta" in default_variants() and not_run_variants(default_variants()) == {}
    assert default_methods()[-1] == "mlp_adam"


def test_fly_with_the_mlp_without_torch_exits_2_before_anything_starts(tmp_path: Path) -> None:
    # GIVEN no torch WHEN ``pmpc-offboard fly --learner mlp`` runs
    res = _child("""
        from pmpc_offboard.cli import main
        sys.exit(main(sys.argv[1:]))
    """, "fly", "--learner", "mlp", "--out", str(tmp_path / "out"))
    # THEN it is a usage error (exit 2) whose message names the extra, and nothing was flown
    assert res.returncode == 2, res.stderr
    assert "[mlp]" in res.stderr and "torch" in res.stderr
    assert not (tmp_path / "out" / "summary.json").exists()
