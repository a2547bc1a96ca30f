"""reinforce_update: minibatch REINFORCE steps, checked against a hand-written loop."""

from __future__ import annotations

import copy

import torch
from torch import nn

from real.planners.reinforce import reinforce_update

torch.set_num_threads(1)


def _problem(n: int) -> tuple[nn.Module, torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    net = nn.Linear(3, 4)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=g))
    x = torch.randn(n, 3, generator=g)
    actions = torch.randint(0, 4, (n,), generator=g)
    adv = torch.randn(n, generator=g)
    return net, x, actions, adv


def test_steps_are_adam_on_minus_advantage_log_prob_over_the_drawn_minibatches() -> None:
    # 10 rows in minibatches of 4: two minibatches an epoch, from a fresh permutation each
    # epoch; the 2 rows left over are not used that epoch. The loss returned is the mean
    # minibatch loss of the last epoch.
    net, x, actions, adv = _problem(10)
    ref = copy.deepcopy(net)
    loss = reinforce_update(
        net,
        torch.optim.Adam(net.parameters(), lr=0.1),
        x,
        actions,
        adv,
        epochs=2,
        minibatch=4,
        generator=torch.Generator().manual_seed(7),
    )
    opt = torch.optim.Adam(ref.parameters(), lr=0.1)
    g = torch.Generator().manual_seed(7)
    last = []
    for _ in range(2):
        perm = torch.randperm(10, generator=g)
        last = []
        for i in range(2):
            idx = perm[i * 4 : (i + 1) * 4]
            logp = torch.log_softmax(ref(x[idx]), -1)[torch.arange(4), actions[idx]]
            step_loss = -(adv[idx] * logp).mean()
            opt.zero_grad()
            step_loss.backward()
            opt.step()
            last.append(float(step_loss.detach()))
    for p, q in zip(net.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(p, q)
    assert abs(loss - sum(last) / 2) < 1e-6


def test_a_positive_advantage_raises_the_chosen_actions_probability() -> None:
    net, x, _, _ = _problem(8)
    actions = torch.full((8,), 2)
    before = torch.softmax(net(x), -1)[:, 2].detach()
    reinforce_update(
        net,
        torch.optim.SGD(net.parameters(), lr=0.05),
        x,
        actions,
        torch.ones(8),
        epochs=1,
        minibatch=8,
        generator=torch.Generator().manual_seed(0),
    )
    after = torch.softmax(net(x), -1)[:, 2].detach()
    assert bool((after > before).all())


def test_an_empty_batch_is_a_no_op_and_a_single_row_is_not() -> None:
    net, x, actions, adv = _problem(1)
    before = [p.detach().clone() for p in net.parameters()]
    opt = torch.optim.Adam(net.parameters(), lr=0.1)
    g = torch.Generator().manual_seed(0)
    state = g.get_state()
    empty = reinforce_update(
        net, opt, x[:0], actions[:0], adv[:0], epochs=3, minibatch=4, generator=g
    )
    assert empty == 0.0 and torch.equal(g.get_state(), state)
    assert all(torch.equal(p, q) for p, q in zip(net.parameters(), before, strict=True))
    one = reinforce_update(net, opt, x, actions, adv, epochs=1, minibatch=4, generator=g)
    assert one != 0.0
    assert not all(torch.equal(p, q) for p, q in zip(net.parameters(), before, strict=True))
