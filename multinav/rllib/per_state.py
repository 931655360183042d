"""C++ kernels of the deep level's Q-nets (``per_state.cpp``): a whole SGD step of the paper's net, every member's
three passes, loss, backward, clipping and Adam in one call (:class:`WholeSGDStep`, what training runs), the paper
net's whole pass, forward and backward (:func:`dueling_q`: acting, evaluation, and the autograd path), and the
per-automaton-state layer ``relu(x @ W[g] + b[g])`` over runs of rows that select kernel g, forward and backward in one
call per pass (:func:`per_state_relu`, the reference network's block layers).

Why the whole step in one call. Stepped pass by pass, each pass and the optimiser stream over all members' weights,
which together outgrow the L2 cache, and every step pays a dozen torch ops, autograd, clipping and Adam's per-tensor
calls; member after member, one member's weights, moments and gradient stay in cache from its first pass to its Adam
step.

Why kernels of our own. On CPU ``torch.nn.functional.grouped_mm`` is a loop of ATen matmuls (a dispatch, views and a
host read of the offsets per group), and the selected kernels must first be gathered into a new tensor; a pass of the
whole net is a dozen torch ops over all members and their autograd nodes. In one call each member's rows go through
its net while its weights are in cache. Measured: REPRODUCTION.md §The C++ kernels.

Both compute each member's rows on their own, in a fixed order, so a member's floats are the same alone or batched
with others (as with torch's ops); they differ from torch's by float rounding (≤ 1e-5 on these values).

Floats are the same on every CPU: no fused multiply-adds (``-ffp-contract=off``), matrix products that sum each output
over k in order in one lane, and reductions in a fixed number of lanes (16) whatever the vector width. The library
targets the highest x86-64 level the CPU has (:func:`target`), for speed only: a test builds it for the baseline,
v3 and v4 levels and compares their floats bit for bit. run.yaml records the build (:func:`kernel_build`).

The library is compiled on first use with the C++ compiler of the machine (``$CXX``, else ``c++``/``g++``/``clang++``;
about 1 s) into ``$MULTINAV_CACHE`` (default ``~/.cache/multinav``), named by a hash of its source, flags and
compiler, written atomically (concurrent workers may build it at once). Without a compiler, or with
``MULTINAV_PER_STATE=torch``, torch's ops run (a warning says so once): the same maths, slower, other floats at
rounding; so run.yaml records which made a run and why (:func:`kernel_build`), and a run resumes only on its own
(:func:`multinav.run_store.check_implementation`).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import torch
from torch.nn import functional as F

from multinav.environment import compiler as find_compiler

logger = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("per_state.cpp")
# -ffp-contract=off: no fused multiply-adds, whose rounding differs from a multiply then an add, so that (with the
# reductions' fixed width in the source) the floats are the same whichever instruction set the library targets.
# -fno-math-errno: sqrt need not set errno (never read), so Adam's loop vectorises (same results).
FLAGS = ["-O3", "-ffp-contract=off", "-fno-math-errno", "-std=c++17", "-shared", "-fPIC"]
#: x86-64 microarchitecture levels and the CPU flags (as /proc/cpuinfo names them) each needs beyond the last.
_X86_LEVELS = [("x86-64-v2", {"cx16", "lahf_lm", "popcnt", "sse4_1", "sse4_2", "ssse3"}),
               ("x86-64-v3", {"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"}),
               ("x86-64-v4", {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"})]
_P, _I = ctypes.c_void_p, ctypes.c_int64
_library: ctypes.CDLL | None | bool = False  # False: not tried yet; None: unavailable (torch path)
_fallback: str | None = None  # why torch's ops run (the warning's, and run.yaml's, reason)
_unwarned = False  # a fallback found by a quiet library() call, not warned of yet


def target() -> str:
    """The instruction set the library is built for: ``$MULTINAV_KERNEL_TARGET``, else the highest x86-64 level
    this CPU has (``x86-64``, ``-v2``, ``-v3``, ``-v4``), else ``native`` off x86-64. A named level, not
    ``-march=native``, so that a build names what it assumes; the floats do not depend on it (``FLAGS``)."""
    if os.environ.get("MULTINAV_KERNEL_TARGET"):
        return os.environ["MULTINAV_KERNEL_TARGET"]
    if platform.machine() not in ("x86_64", "AMD64"):
        return "native"
    try:
        flags = set(next(line for line in Path("/proc/cpuinfo").read_text().splitlines()
                         if line.startswith("flags")).split(":", 1)[1].split())
    except (OSError, StopIteration):
        return "x86-64"
    level = "x86-64"
    for name, needs in _X86_LEVELS:
        if not needs <= flags:
            break
        level = name
    return level


def build_flags() -> list[str]:
    """The compiler's flags for this machine's build (run.yaml records them with the compiler's version)."""
    return [*FLAGS, f"-march={target()}", *(["-mtune=generic"] if target() != "native" else [])]


def compiler_version(compiler: str) -> str:
    done = subprocess.run([compiler, "--version"], capture_output=True, text=True)
    return (done.stdout.strip().splitlines() or ["unknown"])[0]


def _build(compiler: str) -> Path:
    source = SOURCE.read_bytes()
    flags = build_flags()
    key = hashlib.sha256(b"\0".join([source, " ".join(flags).encode(), compiler.encode(),
                                     compiler_version(compiler).encode(), platform.machine().encode()])
                         ).hexdigest()[:16]
    cache = Path(os.environ.get("MULTINAV_CACHE", Path.home() / ".cache" / "multinav"))
    target = cache / f"per_state-{key}.so"
    if not target.exists():
        cache.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=cache)
        os.close(fd)
        try:
            done = subprocess.run([compiler, *flags, "-o", tmp, str(SOURCE)], capture_output=True, text=True)
            if done.returncode != 0:
                last = (done.stderr.strip().splitlines() or ["no message"])[-1]
                raise RuntimeError(f"{compiler} exited {done.returncode}: {last}")
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return target


def library(warn: bool = True) -> ctypes.CDLL | None:
    """The compiled kernels (built on first use), or None when torch's ops run (see the module docstring), warned of
    once; ``warn`` False defers the warning, so that a resume refused for its implementation is one line."""
    global _library, _fallback, _unwarned
    if _library is False:
        reason = None
        if os.environ.get("MULTINAV_PER_STATE", "") == "torch":
            reason = "MULTINAV_PER_STATE=torch"
        elif (compiler := find_compiler()) is None:
            reason = "no C++ compiler found ($CXX, c++, g++, clang++)"
        else:
            try:
                lib = ctypes.CDLL(str(_build(compiler)))
            except (OSError, RuntimeError) as err:
                reason = f"building {SOURCE.name} failed: {err}"
            else:
                lib.per_state_forward.argtypes = [_P, _P, _P, _P, _P, _I, _I, _I, _P]
                lib.per_state_backward.argtypes = [_P, _P, _P, _P, _P, _P, _I, _I, _I, _P, _P, _P, _P]
                lib.dueling_q_forward.argtypes = [_I, _I, _I, _P, _I, _I, _P, _P, _P, _P, _P, _I, _I, _P, _P, _P,
                                                  _I, _P, _P]
                lib.dueling_q_backward.argtypes = [_I, _I, _I, _P, _I, _I, _P, _P, _P, _I, _I, _P, _P, _I, _P, _P,
                                                   _P, _P, _P, _P, _P, _P]
                for step in (lib.dqn_sgd_step, lib.reference_sgd_step):
                    step.argtypes = [_I, _I, _I, _P, _I, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P,
                                     *[ctypes.c_float] * 7, _P, _P, _P, _P]
                lib.members_q.argtypes = [_I, _I, _P, _I, _I, _P, _P, _P, _P, _P, _P]
                _library = lib
        if reason is not None:
            _library, _fallback, _unwarned = None, reason, True
    if warn and _unwarned:
        logger.warning("multinav: the deep level's Q-nets run on torch's ops, not the C++ kernels (%s); same "
                       "maths, its training loop about 1.5x slower", _fallback)
        _unwarned = False
    return _library


def kernel_build(warn: bool = True) -> dict:
    """What the Q-nets of this process run on, for run.yaml: the compiler, its version and flags, or torch's ops and
    why (``warn``: as :func:`library`)."""
    lib = library(warn)
    if lib is None:
        return {"implementation": "torch", "reason": _fallback}
    compiler = find_compiler()
    return {"implementation": "c++", "compiler": compiler, "compiler_version": compiler_version(compiler),
            "flags": build_flags()}


def implementation() -> str:
    """What the Q-nets run on (``bench dqn`` prints it)."""
    lib = library()
    return "torch's ops" if lib is None else f"the C++ kernels ({lib._name})"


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


def _pointers(tensors: list[torch.Tensor], ctype=ctypes.c_void_p):
    return (ctype * max(1, len(tensors)))(*[t.data_ptr() for t in tensors])


class _DuelingQ(torch.autograd.Function):
    """The paper net's pass in C++, its backward too (``dueling_q_forward`` keeps the activations)."""

    @staticmethod
    def forward(ctx, x, automaton, share, n_hidden, *params):
        lib = library()
        batches, rows, d_in = x.shape
        members = batches * share
        ws, bs = params[:n_hidden], params[n_hidden:2 * n_hidden]
        block_w, block_b, head_w, head_b = params[2 * n_hidden:]
        widths = (ctypes.c_int64 * max(1, n_hidden))(*[w.shape[-1] for w in ws])
        n_actions = head_w.shape[-1] - 1
        q = torch.empty(members, rows, n_actions)
        saved = None
        if any(ctx.needs_input_grad[4:]):  # a pass with gradient (of a parameter): keep the activations
            saved = torch.empty(members * rows * (sum(w.shape[-1] for w in ws) + block_w.shape[-1]))
        lib.dueling_q_forward(members, share, rows, x.data_ptr(), d_in, n_hidden, widths, _pointers(ws), _pointers(bs),
                              block_w.data_ptr(), block_b.data_ptr(), block_w.shape[1], block_w.shape[-1],
                              automaton.data_ptr(), head_w.data_ptr(), head_b.data_ptr(), n_actions, q.data_ptr(),
                              None if saved is None else saved.data_ptr())
        ctx.n_hidden, ctx.widths, ctx.share = n_hidden, widths, share
        ctx.save_for_backward(x, automaton, saved, *params)
        return q

    @staticmethod
    def backward(ctx, grad_q):
        x, automaton, saved, *params = ctx.saved_tensors
        n_hidden = ctx.n_hidden
        grad_q = grad_q.contiguous()
        grads = [torch.zeros_like(p) for p in params]
        ws, block_w, head_w = params[:n_hidden], params[2 * n_hidden], params[2 * n_hidden + 2]
        batches, rows, d_in = x.shape
        library().dueling_q_backward(
            batches * ctx.share, ctx.share, rows, x.data_ptr(), d_in, n_hidden, ctx.widths, _pointers(ws),
            block_w.data_ptr(), block_w.shape[1], block_w.shape[-1], automaton.data_ptr(), head_w.data_ptr(),
            head_w.shape[-1] - 1, saved.data_ptr(), grad_q.data_ptr(), _pointers(grads[:n_hidden]),
            _pointers(grads[n_hidden:2 * n_hidden]), *[g.data_ptr() for g in grads[2 * n_hidden:]])
        return (None, None, None, None, *grads)


def dueling_q(x: torch.Tensor, automaton: torch.Tensor, hidden_w: list[torch.Tensor], hidden_b: list[torch.Tensor],
              block_w: torch.Tensor, block_b: torch.Tensor, head_w: torch.Tensor,
              head_b: torch.Tensor, share: int = 1) -> torch.Tensor | None:
    """Q-values [m, B, A] of stacked paper Dueling nets (:class:`~multinav.rllib.module.StackedDuelingQNet`'s
    parameters, member axis first) for rows ``x`` [m / share, B, d] in automaton states [m / share, B] (member i
    reads batch i // share: the rows of a seed's members, or ``share`` = m for rows shared by all), in one C++ call
    (``dueling_q_forward`` of ``per_state.cpp``) and, with gradient, one for the backward: a pass without a dozen
    torch ops and their autograd nodes. None when the kernels are not available (the caller runs torch's ops)."""
    if library() is None or x.dtype != torch.float32:
        return None
    params = [t.contiguous() for t in (*hidden_w, *hidden_b, block_w, block_b, head_w, head_b)]
    return _DuelingQ.apply(x.contiguous(), automaton.long().contiguous(), share, len(hidden_w), *params)


def net_dims(network: str, params: list[torch.Tensor]) -> tuple[int, list[int]]:
    """The kernels' description of a stacked net from its parameters in the whole step's order
    (``whole_step_parameters`` of the net): (1 for the reference's graph, else 0; d_in, n_hidden, widths...,
    n_automaton, units, [head units,] n_actions)."""
    if network == "reference":
        n = (len(params) - 14) // 4
        block_w, out_w, adv_w = params[4 * n], params[4 * n + 4], params[4 * n + 12]
        return 1, [params[0].shape[1] if n else block_w.shape[2], n, *[w.shape[-1] for w in params[:n]],
                   block_w.shape[1], block_w.shape[-1],
                   out_w.shape[-1], adv_w.shape[-1]]
    n = (len(params) - 4) // 2
    block_w, head_w = params[2 * n], params[2 * n + 2]
    return 0, [params[0].shape[1] if n else block_w.shape[2], n, *[w.shape[-1] for w in params[:n]],
               block_w.shape[1], block_w.shape[-1], head_w.shape[-1] - 1]


class MembersQ:
    """Q-values and greedy actions of some members of a stacked net in one C++ call (``members_q`` of
    ``per_state.cpp``), reading the parameters in place (the selected members' weights are not copied): an acting
    step is one call, not a module forward (the reference net's: a dozen torch ops). A member's Q-values are the
    floats of its passes in :class:`WholeSGDStep` and, the paper's, of :func:`dueling_q`, so its argmax is theirs.
    Made for these tensors (their addresses are read once): the nets update their parameters in place."""

    def __init__(self, network: str, params: list[torch.Tensor]):
        if not all(p.is_contiguous() and p.dtype == torch.float32 for p in params):
            raise ValueError("the members' passes read the parameters in place: they must be contiguous float32")
        self.params = params  # held: the pointer array points into them
        self.pointers = _pointers(params)
        self.reference, dims = net_dims(network, params)
        self.dims = (ctypes.c_int64 * len(dims))(*dims)
        self.n_actions = dims[-1]

    @classmethod
    def build(cls, network: str, params: list[torch.Tensor]) -> MembersQ | None:
        """The call for these parameters, or None without the kernels (the caller runs the module's forward)."""
        return None if library() is None else cls(network, params)

    def __call__(self, members: torch.Tensor, x: torch.Tensor, automaton: torch.Tensor, share: int = 1,
                 greedy: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Q-values [n, B, A] of ``members`` (int64 indices into the stack, n of them), member i on batch
        i // ``share`` of ``x`` [n / share, B, d] and ``automaton`` [n / share, B]; with ``greedy`` also each row's
        greedy action [n, B] (torch's argmax: the first of equal maxima)."""
        n, (batches, rows, _) = len(members), x.shape
        if batches * share != n:
            raise ValueError(f"{batches} batches of rows for {n} members sharing {share}")
        x, automaton = x.contiguous(), automaton.long().contiguous()
        q = torch.empty(n, rows, self.n_actions)
        actions = torch.empty(n, rows, dtype=torch.int64) if greedy else None
        library().members_q(self.reference, n, members.data_ptr(), share, rows, x.data_ptr(), automaton.data_ptr(),
                            self.dims, self.pointers, q.data_ptr(), _ptr(actions))
        return q, actions


class WholeSGDStep:
    """Whole SGD steps of a stacked Dueling net (``network``: the paper's or the reference's graph), consecutive ones
    in one C++ call (``dqn_sgd_step`` / ``reference_sgd_step`` of ``per_state.cpp``): double-Q Huber loss,
    backward, per-member global-norm clipping and Adam, member after member, in place on ``params`` (the net's
    ``whole_step_parameters``: member axis first) and the Adam state (``exp_avg``, ``exp_avg_sq`` as the parameters,
    ``steps[p]`` [members]), reading ``target``. Made once for these tensors (:meth:`build`; their addresses are
    read then): a new one is needed when any is replaced (Adam's state on a restore)."""

    def __init__(self, network, params, target, exp_avg, exp_avg_sq, steps):
        tensors = (params, target, exp_avg, exp_avg_sq, steps)
        if not all(t.is_contiguous() and t.dtype == torch.float32 for ts in tensors for t in ts):
            raise ValueError("the whole SGD step updates in place: parameters and Adam state must be contiguous "
                             "float32")
        self.tensors = tensors  # held: the pointer arrays below point into them
        self.pointers = [_pointers(ts) for ts in tensors]
        reference, dims = net_dims(network, params)
        self.dims = (ctypes.c_int64 * len(dims))(*dims)
        self.kernel = library().reference_sgd_step if reference else library().dqn_sgd_step
        self._indices: dict[tuple, torch.Tensor] = {}

    @classmethod
    def build(cls, network, params, target, exp_avg, exp_avg_sq, steps) -> WholeSGDStep | None:
        """The step for these tensors, or None without the kernels (the caller runs the autograd path: the same
        maths)."""
        return None if library() is None else cls(network, params, target, exp_avg, exp_avg_sq, steps)

    def __call__(self, member_index: list[int], group: int, x: torch.Tensor, automaton: torch.Tensor,
                 next_x: torch.Tensor, next_automaton: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
                 terminated: torch.Tensor, weights: torch.Tensor, *, rows_per_step: int, gamma: float,
                 huber_delta: float, grad_clip: float, lr: float, betas: tuple[float, float],
                 eps: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list[list[bool]]]:
        """Step ``member_index``, ``group`` consecutive members to a seed whose rows are batch b of ``x``
        [b, n, d], ``automaton`` [b, n] and the other columns [b, n]; ``rewards`` [b * group, n], each member's own:
        n / ``rows_per_step`` SGD steps, on consecutive minibatches of ``rows_per_step`` rows. Returns (|TD errors|
        [b * group, n], losses and gradient norms [steps, b * group], whether each seed was stepped [steps][b]: a
        non-finite norm skips the seed's whole step)."""
        batches, total_rows, _ = x.shape
        steps, rest = divmod(total_rows, rows_per_step)
        if rest or not steps:
            raise ValueError(f"{total_rows} rows are not whole minibatches of {rows_per_step}")
        n = batches * group
        td, loss, norm = torch.empty(n, total_rows), torch.empty(steps, n), torch.empty(steps, n)
        stepped = (ctypes.c_uint8 * (steps * batches))()
        columns = [t.contiguous() for t in (x, automaton.long(), next_x, next_automaton.long(), actions.long(),
                                            rewards, terminated.float(), weights)]
        key = tuple(member_index)
        index = self._indices.get(key)
        if index is None:
            index = self._indices[key] = torch.tensor(member_index, dtype=torch.int64)
        self.kernel(steps, batches, group, index.data_ptr(), rows_per_step, *[c.data_ptr() for c in columns],
                    self.dims, *self.pointers, gamma, huber_delta, grad_clip, lr, betas[0], betas[1], eps,
                    td.data_ptr(), loss.data_ptr(), norm.data_ptr(), stepped)
        return td, loss, norm, [[bool(v) for v in stepped[k * batches:(k + 1) * batches]] for k in range(steps)]
