"""Training is the same bits on every x86-64 CPU (gradband.agents.determinism): the same agents
trained in fresh processes whose compiled code targets other CPUs (Numba's target, ATen's
dispatch; a fresh Numba cache each, as the cache holds host-specific code) get the same weights."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import llvmlite.binding as ll
import numba
import numpy as np
import pytest
import torch

from gradband.agents import fused
from gradband.agents.determinism import FAST_MATH_ENV, DenseAdam

TRAIN = r"""
import hashlib, json, torch
torch.set_num_threads(1)
from gradband.agents.a2c import BatchedTrainer, TrainConfig
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps
tr = BatchedTrainer(generate_maps(10, 6, density=0.1, seed=0), EnvConfig(observation="blind"), TrainConfig(seed=0))
for _ in range(25):
    tr.update()
tr.evaluate()
h = hashlib.sha256()
for k, v in sorted(tr.model.state_dict().items()):
    h.update(k.encode()); h.update(v.detach().contiguous().numpy().tobytes())
print(json.dumps({"weights": h.hexdigest(), "solved_at": tr.solved_at.tolist(),
                  "path": tr.path_length.tolist(), "aten": torch.backends.cpu.get_cpu_capability()}))
"""

#: Another x86-64 CPU, as far as the compiled code can tell: Numba compiling for a generic
#: x86-64 (SSE2, no FMA: vectors of 4 floats instead of the host's 8 or 16) and ATen's kernels
#: for CPUs without AVX2.
GENERIC = {"NUMBA_CPU_NAME": "generic", "NUMBA_CPU_FEATURES": "", "ATEN_CPU_CAPABILITY": "default"}
AVX2 = {"NUMBA_CPU_NAME": "haswell", "NUMBA_CPU_FEATURES": "", "ATEN_CPU_CAPABILITY": "avx2"}


def _train(tmp_path: Path, name: str, env: dict[str, str]) -> dict[str, object]:
    cache = tmp_path / name
    cache.mkdir()
    src = str(Path(__file__).resolve().parent.parent / "src")
    full = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_CPU", "ATEN_CPU", FAST_MATH_ENV))}
    full.update(env, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", TRAIN], env=full, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _is_x86_64() -> bool:
    return ll.get_process_triple().startswith("x86_64")


@pytest.mark.skipif(not _is_x86_64(), reason="the emulated targets are x86-64 CPUs")
def test_training_is_the_same_bits_for_every_x86_64_target(tmp_path: Path) -> None:
    host = _train(tmp_path, "host", {})
    for name, env in (("generic", GENERIC), ("avx2", AVX2)):
        other = _train(tmp_path, name, env)
        assert other["aten"] == env["ATEN_CPU_CAPABILITY"].upper()  # the emulation took
        assert other == {**host, "aten": other["aten"]}, name


@pytest.mark.skipif(
    not _is_x86_64() or not ll.get_host_cpu_features().get("avx2", False),
    reason="the control needs a host whose vectors are wider than a generic x86-64's",
)
def test_the_emulated_target_changes_the_fast_math_kernels(tmp_path: Path) -> None:
    """The control: the kernels as they were (fast-math, for the host) do give other weights on
    the generic target, so the test above would fail without the reproducible arithmetic."""
    fast = {FAST_MATH_ENV: "1"}
    host, generic = _train(tmp_path, "host", fast), _train(tmp_path, "generic", {**fast, **GENERIC})
    assert host["weights"] != generic["weights"]


def test_one_switch_for_the_kernels_and_the_optimizer() -> None:
    assert fused.FAST_MATH_ENV == FAST_MATH_ENV


@pytest.mark.parametrize("n", [0, 1, 7, 15, 16, 17, 64, 100])
def test_dot_kernel_sums_in_the_documented_order(n: int) -> None:
    """The compiled dot product (one 16-lane LLVM vector) gives the reference's bits, for every
    tail length, on contiguous and on strided inputs."""
    rng = np.random.default_rng(n)
    w = rng.standard_normal((2, n)).astype(np.float32)
    h = rng.standard_normal(n).astype(np.float32)

    @numba.njit
    def compiled(w: np.ndarray, h: np.ndarray, n: int) -> float:
        return fused._dot(w, h, n)

    ref = fused._dot(w[0], h, n)
    assert np.float32(compiled(w[0], h, n)).tobytes() == np.float32(ref).tobytes()
    strided = np.asfortranarray(w)[0]  # a view with a stride of 2 floats
    assert np.float32(compiled(strided, h, n)).tobytes() == np.float32(ref).tobytes()
    if n:
        assert ref == pytest.approx(float(np.dot(w[0].astype(np.float64), h)), rel=1e-4, abs=1e-4)


def test_dense_adam_is_torch_adam() -> None:
    gen = torch.Generator().manual_seed(0)
    shapes = [(3, 1, 8), (3, 8, 5), (3, 1, 5), (4,)]
    ours = [torch.randn(s, generator=gen) for s in shapes]
    ref = [p.clone() for p in ours]
    opt, ref_opt = DenseAdam(ours, lr=0.03), torch.optim.Adam(ref, lr=0.03)
    for step in range(5):
        for i, (p, q) in enumerate(zip(ours, ref)):
            g = torch.randn(p.shape, generator=gen)
            p.grad = None if (step, i) == (2, 1) else g  # a parameter without gradient: no step
            q.grad = None if (step, i) == (2, 1) else g.clone()
        opt.step()
        ref_opt.step()
        opt.zero_grad()
    for p, q in zip(ours, ref):
        torch.testing.assert_close(p, q)
