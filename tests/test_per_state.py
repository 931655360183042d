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


def _stepped_trainers(tmp_path, monkeypatch, shaped, grad_clip, restore=False, network="paper"):
    """Two batches of seeds 3 and 4 from the same state, 8 SGD steps each: one with the whole step in C++, one on
    the autograd path (loss in torch, backward, clipping, MemberAdam); with ``restore``, each learner's state is
    set from its own saved state after 4 steps (Adam's state becomes new tensors, as on a restore)."""
    from multinav.rllib import level as deep
    from test_dqn import context, corridor_level

    level = corridor_level(1000, shaped=shaped, learning_starts=300, updates_per_step=2, grad_clip=grad_clip,
                           network=network)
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
@pytest.mark.parametrize("shaped, grad_clip, restore, network", [
    (True, 40.0, False, "paper"), (False, 40.0, False, "paper"),
    (True, 1e-3, False, "paper"),  # every step clips
    (True, 40.0, True, "paper"),  # the step must follow Adam's state into its new tensors, not update the old ones
    (True, 40.0, False, "reference"), (False, 40.0, False, "reference"), (True, 1e-3, False, "reference"),
    (True, 40.0, True, "reference"),
])
def test_the_whole_sgd_step_in_one_call_is_the_autograd_step(tmp_path, monkeypatch, shaped, grad_clip, restore,
                                                             network):
    from test_batched_seeds import member_state

    whole, autograd = _stepped_trainers(tmp_path, monkeypatch, shaped, grad_clip, restore, network)
    for g in (0, 1):
        expected = member_state(autograd, g)
        got = member_state(whole, g)
        assert got.keys() == expected.keys()
        for key, value in expected.items():  # float rounding only, grown through 8 Adam steps (lr 1e-3): the
            # reference net's sums run over 256 units, and an Adam step normalises a gradient near 0 to a full step
            torch.testing.assert_close(got[key], value, rtol=1e-4, atol=1e-6 if network == "paper" else 1e-5)
        np.testing.assert_allclose(whole.runs[g].replay.sum_tree, autograd.runs[g].replay.sum_tree, rtol=1e-4, atol=1e-5)
    assert whole.learner.num_sgd_steps == autograd.learner.num_sgd_steps == [8, 8]
    # The step did something: the online nets moved away from the targets (not synced within 8 steps).
    online = dict(whole.module.qnet.named_parameters())
    target = dict(whole.module.target_qnet.named_parameters())
    moved = ("head_w", "weights.0") if network == "paper" else (
        "weights.0", "scales.0", "shifts.0", "block_w", "block_scale", "block_shift", "out_w", "value_hidden_w",
        "adv_hidden_w", "value_w", "value_b", "adv_w", "adv_b")
    assert all(not torch.equal(online[k], target[k]) for k in moved)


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


def _perturbed_net(network, seeds, gen, members=2):
    from multinav.rllib.module import NETWORKS

    net = NETWORKS[network](members=members, state_dim=6, n_automaton=10, n_actions=6, hiddens=[64, 64],
                            block_units=64, seed=seeds)
    with torch.no_grad():  # non-zero biases and shifts, scales off 1: their indexing and gradients are checked too
        for p in net.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.1)
    return net


@pytest.mark.skipif(per_state.library() is None, reason="no C++ compiler")
@pytest.mark.parametrize("network", ["paper", "reference"])
def test_the_whole_steps_loss_and_gradient_are_autograds(network):
    """One whole step from a given state, read before Adam changes anything (lr 0: the first moment is 0.1 times the
    gradient): the TD errors, losses, norms and every parameter's gradient of torch's ops and autograd, for two
    seeds of two members, rows in any automaton order, some terminal."""
    from multinav.rllib.learner import double_q_loss
    from multinav.rllib.module import _StackedNet

    gen = torch.Generator().manual_seed(7)
    net, target = _perturbed_net(network, [0, 1], gen), _perturbed_net(network, [2, 3], gen)
    rows, gamma, delta = 64, 0.9, 1.0
    state, next_state = torch.randn(2, rows, 6, generator=gen), torch.randn(2, rows, 6, generator=gen)
    automaton, next_automaton = (torch.randint(0, 10, (2, rows), generator=gen) for _ in range(2))
    actions = torch.randint(0, 6, (2, rows), generator=gen)
    rewards = torch.randn(4, rows, generator=gen)
    terminated = (torch.rand(2, rows, generator=gen) < 0.2).float()
    weights = torch.rand(2, rows, generator=gen)
    params = net.whole_step_parameters()

    q = _StackedNet.forward(net, state, automaton)  # torch's ops, with gradient
    with torch.no_grad():
        q_next, q_target = _StackedNet.forward(net, next_state, next_automaton), \
            _StackedNet.forward(target, next_state, next_automaton)
    per_member = lambda t: t.repeat_interleave(2, dim=0)  # noqa: E731
    loss, td = double_q_loss(q, q_next, q_target, per_member(actions), rewards, per_member(terminated),
                             per_member(weights), gamma, delta)
    grads = torch.autograd.grad(loss.sum(), params)
    norm = torch.stack([torch.linalg.vector_norm(g.reshape(4, -1), dim=1) for g in grads]).norm(dim=0)

    online = [p.detach().clone() for p in params]
    exp_avg = [torch.zeros_like(p) for p in online]
    step = per_state.WholeSGDStep(network, online, [p.detach().clone() for p in target.whole_step_parameters()],
                                  exp_avg, [torch.zeros_like(p) for p in online], [torch.zeros(4) for _ in online])
    td_got, loss_got, norm_got, stepped = step(
        [0, 1, 2, 3], 2, state, automaton, next_state, next_automaton, actions, rewards, terminated, weights,
        rows_per_step=rows, gamma=gamma, huber_delta=delta, grad_clip=1e9, lr=0.0, betas=(0.9, 0.999), eps=1e-8)
    assert stepped == [[True, True]] and (td > delta).any() and (td < delta).any()  # both sides of the Huber loss
    torch.testing.assert_close(td_got, td, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(loss_got[0], loss.detach(), rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(norm_got[0], norm, rtol=1e-5, atol=1e-7)
    for got, want, p in zip(exp_avg, grads, params):
        assert got.shape == p.shape
        torch.testing.assert_close(got / 0.1, want, rtol=1e-4, atol=1e-6)
    assert all(torch.equal(a, b) for a, b in zip(online, params))  # lr 0: nothing moved


@pytest.mark.skipif(per_state.library() is None, reason="no C++ compiler")
@pytest.mark.parametrize("network", ["paper", "reference"])
def test_the_members_pass_is_the_torch_ops_and_its_argmax(network):
    """MembersQ (acting, evaluation, the reference net's passes without gradient): the Q-values of torch's ops for
    any members, rows per seed or shared; its greedy actions are argmax of its Q-values (the first of equal maxima);
    and for the paper's net its floats are those of the pass training and acting used before (dueling_q), bit for
    bit, so the paper net's actions cannot change."""
    from multinav.rllib.module import _StackedNet

    gen = torch.Generator().manual_seed(11)
    net = _perturbed_net(network, [0, 1, 2], gen)
    call = net.members_call()
    state, automaton = torch.randn(3, 37, 6, generator=gen), torch.randint(0, 10, (3, 37), generator=gen)
    for members, rows, share in [(None, slice(None), 2), (slice(2, 6), slice(1, None), 2),
                                 (torch.tensor([5, 0, 3]), slice(0, 1), 3)]:
        x, q = (state[rows], automaton[rows]) if share == 2 else (state[0:1], automaton[0:1])
        with torch.no_grad():
            expected = _StackedNet.forward(net, x if share == 2 else x[0], q if share == 2 else q[0], members)
        got, greedy = call(net.member_index(members), x, q, share, greedy=True)
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        assert torch.equal(greedy, got.argmax(dim=-1))
        if network == "paper":
            with torch.no_grad():
                assert torch.equal(got, net(x if share == 2 else x[0], q if share == 2 else q[0], members))
    tie = torch.tensor([[[1.0, 3.0, 3.0, -1.0, 0.0, 3.0]], [[float("nan"), 0.0, 1.0, float("nan"), 0.0, 0.0]]])
    assert tie.argmax(dim=-1).tolist() == [[1], [0]]  # what members_q's argmax follows


@pytest.mark.skipif(per_state.library() is None, reason="no C++ compiler")
def test_a_target_net_copied_from_a_net_has_its_own_members_call():
    import copy

    net = _perturbed_net("reference", [0], torch.Generator().manual_seed(1))
    net.members_call()
    target = copy.deepcopy(net)
    with torch.no_grad():
        target.value_b.add_(1.0)  # V + 1: every Q-value + 1
        state, automaton = torch.randn(3, 6), torch.randint(0, 10, (3,))
        torch.testing.assert_close(target(state, automaton), net(state, automaton) + 1.0)
