"""The per-automaton-state layer of the deep level's Q-nets, ``relu(x @ W[g] + b[g])`` over runs of rows that select
kernel g, as one C++ call per pass and its backward (``per_state.cpp``), or torch's grouped matmul.

Why a kernel of our own: on CPU ``torch.nn.functional.grouped_mm`` is a loop of ATen matmuls (a dispatch, views and
a host read of the offsets per group), and the selected kernels must first be gathered into a new tensor. Measured
here (1 thread, 10 members × 64 rows, 64 → 64 units, 50 (member, state) runs as in late Fig. 6 replay, the machine
shared): forward 56 µs against 220 µs for gather + grouped matmul + bias + ReLU; forward and backward 0.44 ms against
1.40 ms; 20 runs (early replay) 0.29 against 0.90 ms. The kernel computes each run on its own in a fixed order, so a
member's floats are the same alone or batched with others (as with torch's loop); they differ from torch's by float
rounding (≤ 1e-6 on these values).

The library is compiled on first use with the C++ compiler of the machine (``$CXX``, else ``c++``/``g++``/``clang++``;
about 1 s) into ``$MULTINAV_CACHE`` (default ``~/.cache/multinav``), named by a hash of its source, flags and
machine, written atomically (concurrent workers may build it at once). Without a compiler, or with
``MULTINAV_PER_STATE=torch``, the torch path runs (a warning says so once): the same maths, slower.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import torch
from torch.nn import functional as F

logger = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("per_state.cpp")
FLAGS = ["-O3", "-march=native", "-std=c++17", "-shared", "-fPIC"]
_P, _I = ctypes.c_void_p, ctypes.c_int64
_library: ctypes.CDLL | None | bool = False  # False: not tried yet; None: unavailable (torch path)


def _compiler() -> str | None:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _build(compiler: str) -> Path:
    source = SOURCE.read_bytes()
    key = hashlib.sha256(b"\0".join([source, " ".join(FLAGS).encode(), compiler.encode(),
                                     platform.machine().encode(), platform.node().encode()])).hexdigest()[:16]
    cache = Path(os.environ.get("MULTINAV_CACHE", Path.home() / ".cache" / "multinav"))
    target = cache / f"per_state-{key}.so"
    if not target.exists():
        cache.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=cache)
        os.close(fd)
        try:
            done = subprocess.run([compiler, *FLAGS, "-o", tmp, str(SOURCE)], capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"{compiler} failed: {done.stderr.strip().splitlines()[-1:]}")
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return target


def library() -> ctypes.CDLL | None:
    """The compiled kernel (built on first use), or None when the torch path runs (see the module docstring)."""
    global _library
    if _library is False:
        reason = None
        if os.environ.get("MULTINAV_PER_STATE", "") == "torch":
            reason = "MULTINAV_PER_STATE=torch"
        elif (compiler := _compiler()) is None:
            reason = "no C++ compiler found ($CXX, c++, g++, clang++)"
        else:
            try:
                lib = ctypes.CDLL(str(_build(compiler)))
            except (OSError, RuntimeError) as err:
                reason = f"building {SOURCE.name} failed: {err}"
            else:
                lib.per_state_forward.argtypes = [_P, _P, _P, _P, _P, _I, _I, _I, _P]
                lib.per_state_backward.argtypes = [_P, _P, _P, _P, _P, _P, _I, _I, _I, _P, _P, _P, _P]
                _library = lib
        if reason is not None:
            logger.warning("multinav: the per-state layer runs on torch's grouped matmul (%s); same maths, about 3x "
                           "slower per pass", reason)
            _library = None
    return _library


def implementation() -> str:
    """Which path the per-state layer runs on (what ``bench dqn`` prints)."""
    lib = library()
    return "torch's grouped matmul" if lib is None else f"the C++ kernel ({lib._name})"


def _ptr(t: torch.Tensor | None):
    return None if t is None else t.data_ptr()


class _PerStateReLU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, kernels, bias, groups, ends):
        lib = library()
        rows, n_in = x.shape
        n_out = kernels.shape[-1]
        z = torch.empty(rows, n_out)
        lib.per_state_forward(x.data_ptr(), kernels.data_ptr(), bias.data_ptr(), groups.data_ptr(), ends.data_ptr(),
                              len(groups), n_in, n_out, z.data_ptr())
        ctx.save_for_backward(x, kernels, z, groups, ends)
        return z

    @staticmethod
    def backward(ctx, grad_z):
        x, kernels, z, groups, ends = ctx.saved_tensors
        grad_z = grad_z.contiguous()
        need_x, need_kernels, need_bias = ctx.needs_input_grad[:3]
        grad_x = torch.empty_like(x) if need_x else None
        # The kernel accumulates both (a kernel can serve several runs of a member); they are cheap to drop after.
        grad_kernels = torch.zeros_like(kernels)
        grad_bias = torch.zeros(kernels.shape[0], kernels.shape[-1])
        scratch = torch.empty_like(z)  # held here: a temporary's memory would be freed before the call
        library().per_state_backward(grad_z.data_ptr(), z.data_ptr(), x.data_ptr(), kernels.data_ptr(),
                                     groups.data_ptr(), ends.data_ptr(), len(groups), x.shape[1], kernels.shape[-1],
                                     scratch.data_ptr(), _ptr(grad_x), grad_kernels.data_ptr(), grad_bias.data_ptr())
        return grad_x, grad_kernels if need_kernels else None, grad_bias if need_bias else None, None, None


def per_state_relu(x: torch.Tensor, kernels: torch.Tensor, bias: torch.Tensor, groups: torch.Tensor,
                   ends: torch.Tensor, key: torch.Tensor) -> torch.Tensor:
    """``relu(x[r] @ kernels[g] + bias[g])`` for the rows r of each run: ``x`` [R, in] in runs, ``kernels``
    [T, in, out], ``bias`` [T, out]; run i is rows [ends[i-1], ends[i]) with kernel ``groups[i]`` (int64),
    ``ends`` int32; ``key`` [R] is each row's kernel (the torch path's bias rows). Returns [R, out]."""
    if x.dtype == torch.float32 and len(groups) and library() is not None:
        return _PerStateReLU.apply(x.contiguous(), kernels.contiguous(), bias.contiguous(), groups.contiguous(),
                                   ends.contiguous())
    return torch.relu(F.grouped_mm(x, kernels.index_select(0, groups), offs=ends) + bias.index_select(0, key))
