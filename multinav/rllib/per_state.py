"""C++ kernels of the deep level's Q-nets (``per_state.cpp``): the per-automaton-state layer ``relu(x @ W[g] + b[g])``
over runs of rows that select kernel g, forward and backward in one call per pass (:func:`per_state_relu`), and
the paper net's whole forward pass without gradient (:func:`dueling_q_forward`: acting, evaluation, the s' passes of
the double-Q target).

Why kernels of our own: on CPU ``torch.nn.functional.grouped_mm`` is a loop of ATen matmuls (a dispatch, views and
a host read of the offsets per group), and the selected kernels must first be gathered into a new tensor. Measured
here (1 thread, 10 members × 64 rows, 64 → 64 units, 50 (member, state) runs as in late Fig. 6 replay, the machine
shared): forward 56 µs against 220 µs for gather + grouped matmul + bias + ReLU; forward and backward 0.44 ms against
1.40 ms; 20 runs (early replay) 0.29 against 0.90 ms. A no-grad pass of the whole net is a dozen torch ops over all
members (~0.4 ms for 10 members in the training loop); in one call each member's rows go through its net while its
weights are in cache: the batched loop went from 0.49 to 0.42 ms per member-update on late replay.

Both compute each member's rows on their own, in a fixed order, so a member's floats are the same alone or batched
with others (as with torch's ops); they differ from torch's by float rounding (≤ 1e-5 on these values).

The library is compiled on first use with the C++ compiler of the machine (``$CXX``, else ``c++``/``g++``/``clang++``;
about 1 s) into ``$MULTINAV_CACHE`` (default ``~/.cache/multinav``), named by a hash of its source, flags and
machine, written atomically (concurrent workers may build it at once). Without a compiler, or with
``MULTINAV_PER_STATE=torch``, torch's ops run (a warning says so once): the same maths, slower.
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
                lib.dueling_q_forward.argtypes = [_I, _I, _P, _I, _I, _P, _P, _P, _P, _P, _I, _I, _P, _P, _P, _I,
                                                  _P]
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


def dueling_q_forward(x: torch.Tensor, automaton: torch.Tensor, hidden_w: list[torch.Tensor],
                      hidden_b: list[torch.Tensor], block_w: torch.Tensor, block_b: torch.Tensor,
                      head_w: torch.Tensor, head_b: torch.Tensor) -> torch.Tensor | None:
    """Q-values [m, B, A] of stacked paper Dueling nets (:class:`~multinav.rllib.module.StackedDuelingQNet`'s
    parameters, member axis first) for rows ``x`` [m, B, d] in automaton states [m, B], without gradient, in one C++
    call (``dueling_q_forward`` of ``per_state.cpp``): the no-grad passes (acting, evaluation, s' of the double-Q
    target) without a dozen torch ops each. None when the kernel is not available (the caller runs torch's ops)."""
    lib = library()
    if lib is None or x.dtype != torch.float32:
        return None
    members, rows, d_in = x.shape
    n_automaton, units = block_w.shape[1], block_w.shape[-1]
    n_actions = head_w.shape[-1] - 1
    # Held in locals until the call returns: a temporary's memory would be freed before it.
    tensors = [t.contiguous() for t in (x, automaton.long(), block_w, block_b, head_w, head_b, *hidden_w, *hidden_b)]
    x, automaton, block_w, block_b, head_w, head_b = tensors[:6]
    ws, bs = tensors[6:6 + len(hidden_w)], tensors[6 + len(hidden_w):]
    widths = (ctypes.c_int64 * max(1, len(ws)))(*[w.shape[-1] for w in ws])
    w_ptrs = (ctypes.c_void_p * max(1, len(ws)))(*[w.data_ptr() for w in ws])
    b_ptrs = (ctypes.c_void_p * max(1, len(bs)))(*[b.data_ptr() for b in bs])
    q = torch.empty(members, rows, n_actions)
    lib.dueling_q_forward(members, rows, x.data_ptr(), d_in, len(ws), widths, w_ptrs, b_ptrs, block_w.data_ptr(),
                          block_b.data_ptr(), n_automaton, units, automaton.data_ptr(), head_w.data_ptr(),
                          head_b.data_ptr(), n_actions, q.data_ptr())
    return q
