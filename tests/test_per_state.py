"""The C++ kernels of the deep level's Q-nets (multinav/rllib/per_state.cpp): the same values and gradients as torch's
ops, the cases their loops split (the register tile's row and column blocks, a scalar tail, a kernel serving several
runs), the same floats for a member alone or batched, the whole SGD step in one call equal to the autograd step (and
skipping a seed whose gradient is not finite), and torch's ops when the kernels cannot be built."""

import logging

import numpy as np
import pytest
import torch

from multinav.rllib import per_state
from multinav.rllib.module import Routing


def _torch_path(x, kernels, bias, route):
    # What per_state_relu computes, in torch's ops (the fallback path written out independently).
    rows = [x[start:end] @ kernels[g] + bias[g]
            for g, start, end in zip(route.groups.tolist(), [0, *route.offsets[:-1].tolist()],
                                     route.offsets.tolist())]
    return torch.relu(torch.cat(rows))


@pytest.mark.parametrize("members,states,rows,n_in,n_out,sort", [
    (10, 10, 64, 64, 64, True),   # the paper's block layer, 10 members (5 shaped seeds)
    (2, 10, 64, 64, 256, True),   # the reference network's block output layer
    (3, 4, 7, 5, 20, True),       # fewer rows than a block of 4, a 16-column block and a 4-column tail
    (2, 10, 9, 6, 70, False),     # runs as the rows come: a kernel serves several runs of a member
])
def test_kernel_matches_torch_forward_and_backward(members, states, rows, n_in, n_out, sort):
    assert per_state.library() is not None, "the C++ kernel did not build on this machine"
    gen = torch.Generator().manual_seed(members * 100 + n_out)
    automaton = torch.randint(0, states - 1, (members, rows), generator=gen)  # the last state: no rows
    if sort:
        automaton = automaton.sort(dim=1).values
    else:  # few enough runs (≤ states) to be taken as they come, with a state coming back
        automaton = torch.tensor([0, 0, 1, 1, 0, 2, 2, 2, 0])[:rows].expand(members, rows).contiguous()
    route = Routing(automaton, states)
    assert route.order is None
    if not sort:
        assert len(route.groups) > len(set(route.groups.tolist()))
    x = torch.randn(members * rows, n_in, generator=gen, requires_grad=True)
    kernels = torch.randn(members * states, n_in, n_out, generator=gen, requires_grad=True)
    bias = torch.randn(members * states, n_out, generator=gen, requires_grad=True)
    grad_z = torch.randn(members * rows, n_out, generator=gen)

    z = per_state.per_state_relu(x, kernels, bias, route.groups, route.offsets, route.key)
    grads = torch.autograd.grad(z, (x, kernels, bias), grad_z)
    z_ref = _torch_path(x, kernels, bias, route)
    grads_ref = torch.autograd.grad(z_ref, (x, kernels, bias), grad_z)

    assert (z > 0).any() and (z == 0).any()  # both sides of the ReLU are exercised
    torch.testing.assert_close(z, z_ref, rtol=1e-5, atol=1e-5)
    for got, want in zip(grads, grads_ref):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    unused = torch.ones(members * states, dtype=torch.bool)
    unused[route.groups] = False
    assert unused.any() and (grads[1][unused] == 0).all() and (grads[2][unused] == 0).all()


def test_member_gives_the_same_floats_alone_or_batched():
    """A run is computed on its own: member 1's rows of a batch of 3 members are bitwise its rows computed alone."""
    gen = torch.Generator().manual_seed(3)
    automaton = torch.randint(0, 10, (3, 64), generator=gen).sort(dim=1).values
    x = torch.randn(3, 64, 64, generator=gen)
    kernels, bias = torch.randn(3, 10, 64, 64, generator=gen), torch.randn(3, 10, 64, generator=gen)
    batch, alone = Routing(automaton, 10), Routing(automaton[1:2], 10)
    z_batch = batch.per_state_relu(x, kernels, bias)
    z_alone = alone.per_state_relu(x[1:2], kernels[1:2], bias[1:2])
    assert torch.equal(z_batch[1:2], z_alone)


def test_torch_path_when_the_kernel_cannot_be_built(tmp_path, monkeypatch, caplog):
    failing = tmp_path / "cxx"
    failing.write_text("#!/bin/sh\necho 'no such flag' >&2\nexit 1\n")
    failing.chmod(0o755)
    monkeypatch.setattr(per_state, "_library", False)
    monkeypatch.setenv("CXX", str(failing))
    monkeypatch.setenv("MULTINAV_CACHE", str(tmp_path / "cache"))
    with caplog.at_level(logging.WARNING, logger=per_state.__name__):
        assert per_state.library() is None
    assert "torch's ops" in caplog.text and "failed" in caplog.text
    assert not list((tmp_path / "cache").glob("*"))  # no half-written library left behind
    route = Routing(torch.tensor([[0, 0, 1, 2]]), 3)
    x, kernels, bias = torch.randn(4, 8), torch.randn(3, 8, 12), torch.randn(3, 12)  # grouped_mm: 16-byte rows
    torch.testing.assert_close(per_state.per_state_relu(x, kernels, bias, route.groups, route.offsets, route.key),
                               _torch_path(x, kernels, bias, route))


def test_forced_torch_path(monkeypatch, caplog):
    monkeypatch.setattr(per_state, "_library", False)
    monkeypatch.setenv("MULTINAV_PER_STATE", "torch")
    with caplog.at_level(logging.WARNING, logger=per_state.__name__):
        assert per_state.library() is None
    assert "MULTINAV_PER_STATE=torch" in caplog.text


def test_library_is_cached_by_source(tmp_path, monkeypatch):
    monkeypatch.setattr(per_state, "_library", False)
    monkeypatch.setenv("MULTINAV_CACHE", str(tmp_path))
    assert per_state.library() is not None
    built, = tmp_path.glob("per_state-*.so")
    stamp = built.stat().st_mtime_ns
    monkeypatch.setattr(per_state, "_library", False)
    assert per_state.library() is not None and built.stat().st_mtime_ns == stamp  # loaded, not rebuilt


@pytest.mark.parametrize("hiddens,block_units,shared_rows", [([64, 64], 64, False), ([8], 20, True), ([], 16, False)])
def test_whole_net_kernel_matches_the_torch_ops(hiddens, block_units, shared_rows):
    """The paper's stacked nets run as one C++ call per pass (dueling_q), its backward too: the Q-values and every
    parameter's gradient of the torch ops, for rows in any automaton order, per group or shared by all members, all
    members or some."""
    from multinav.rllib.module import StackedDuelingQNet, _StackedNet

    assert per_state.library() is not None, "the C++ kernel did not build on this machine"
    net = StackedDuelingQNet(members=2, state_dim=6, n_automaton=10, n_actions=6, hiddens=hiddens,
                             block_units=block_units, seed=[0, 1, 2])
    gen = torch.Generator().manual_seed(len(hiddens))
    with torch.no_grad():  # non-zero biases, so their indexing is checked too
        for p in net.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.1)
    shape = (37,) if shared_rows else (3, 37)
    state = torch.randn(*shape, 6, generator=gen)
    automaton = torch.randint(0, 10, shape, generator=gen)
    params = list(net.parameters())
    for members, rows in [(None, slice(None)), (slice(2, 6), slice(1, None))]:
        args = (state, automaton) if shared_rows else (state[rows], automaton[rows])
        fused = net(*args, members)
        reference = _StackedNet.forward(net, *args, members)  # torch's ops
        assert fused.shape == reference.shape == (6 if members is None else 4, 37, 6)
        torch.testing.assert_close(fused, reference, rtol=1e-5, atol=1e-5)
        grad_q = torch.randn(fused.shape, generator=gen)
        for got, want in zip(torch.autograd.grad(fused, params, grad_q, allow_unused=True),
                             torch.autograd.grad(reference, params, grad_q, allow_unused=True)):
            torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
        with torch.no_grad():
            torch.testing.assert_close(net(*args, members), reference.detach(), rtol=1e-5, atol=1e-5)


def _stepped_trainers(tmp_path, monkeypatch, shaped, grad_clip, restore=False):
    """Two batches of seeds 3 and 4 from the same state, 8 SGD steps each: one with the whole step in C++, one on
    the autograd path (loss in torch, backward, clipping, MemberAdam); with ``restore``, each learner's state is
    set from its own saved state after 4 steps (Adam's state becomes new tensors, as on a restore)."""
    from multinav.rllib import level as deep
    from test_dqn import context, corridor_level

    level = corridor_level(1000, shaped=shaped, learning_starts=300, updates_per_step=2, grad_clip=grad_clip)
    pair = [deep.DeepLevelTrainer([context(level, tmp_path / f"{kind}{s}", seed=s) for s in (3, 4)])
            for kind in ("whole", "autograd")]
    for trainer in pair:
        trainer.train_until(299)
    def steps(trainer):
        trainer.update(trainer.runs, 4)
        if restore:
            trainer.learner.set_state(trainer.learner.get_state(not_components="metrics_logger"))
        trainer.update(trainer.runs, 4)

    real, calls = per_state.WholeSGDStep.__call__, []
    monkeypatch.setattr(per_state.WholeSGDStep, "__call__",  # SGD steps per call: an update call's 4 in one
                        lambda self, *a, **k: calls.append(a[2].shape[1] // k["rows_per_step"]) or real(self, *a, **k))
    steps(pair[0])
    monkeypatch.setattr(per_state.WholeSGDStep, "build", classmethod(lambda *a: None))
    steps(pair[1])
    assert calls == [4, 4] and pair[1].learner._whole_step is False
    return pair


@pytest.mark.skipif(per_state.library() is None, reason="no C++ compiler")
@pytest.mark.parametrize("shaped, grad_clip, restore", [
    (True, 40.0, False), (False, 40.0, False),
    (True, 1e-3, False),  # every step clips
    (True, 40.0, True),  # the step must follow Adam's state into its new tensors, not update the old ones
])
def test_the_whole_sgd_step_in_one_call_is_the_autograd_step(tmp_path, monkeypatch, shaped, grad_clip, restore):
    from test_batched_seeds import member_state

    whole, autograd = _stepped_trainers(tmp_path, monkeypatch, shaped, grad_clip, restore)
    for g in (0, 1):
        expected = member_state(autograd, g)
        got = member_state(whole, g)
        assert got.keys() == expected.keys()
        for key, value in expected.items():
            torch.testing.assert_close(got[key], value, rtol=1e-4, atol=1e-6)  # float rounding only
        np.testing.assert_allclose(whole.runs[g].replay.sum_tree, autograd.runs[g].replay.sum_tree, rtol=1e-4, atol=1e-5)
    assert whole.learner.num_sgd_steps == autograd.learner.num_sgd_steps == [8, 8]
    # The step did something: the online nets moved away from the targets (not synced within 8 steps).
    online = dict(whole.module.qnet.named_parameters())
    target = dict(whole.module.target_qnet.named_parameters())
    assert all(not torch.equal(online[k], target[k]) for k in ("head_w", "weights.0"))


@pytest.mark.skipif(per_state.library() is None, reason="no C++ compiler")
def test_the_whole_sgd_step_skips_a_seed_whose_gradient_is_not_finite(tmp_path):
    from multinav.rllib import level as deep
    from test_batched_seeds import member_state
    from test_dqn import context, corridor_level

    level = corridor_level(1000, shaped=True, learning_starts=300, updates_per_step=2)
    batch = deep.DeepLevelTrainer([context(level, tmp_path / f"s{s}", seed=s) for s in (3, 4)])
    batch.train_until(299)
    with torch.no_grad():
        batch.module.qnet.head_b[3] = float("nan")  # the passive member of seed 4
    before = [member_state(batch, g) for g in (0, 1)]
    batch.update(batch.runs, 4)
    assert batch.learner.num_sgd_steps == [4, 4] and batch.learner.num_skipped_steps == [0, 4]
    after = [member_state(batch, g) for g in (0, 1)]
    for key, value in before[1].items():  # seed 4: nothing stepped
        torch.testing.assert_close(after[1][key], value, rtol=0, atol=0, equal_nan=True)
    assert not torch.equal(after[0]["qnet.head_w"], before[0]["qnet.head_w"])  # seed 3 stepped
    assert after[0]["adam.0.step"].tolist() == [4, 4] and after[1]["adam.0.step"].tolist() == [0, 0]
