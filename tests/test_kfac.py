"""K-FAC: exact natural gradient where K-FAC is exact, conv factors, KL clip, descent, state io."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from rlpack.models import EnvShape, PackingNet
from rlpack.optim import KFAC

DT = torch.float64


def _exact_fisher(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Fisher of a unit-variance Gaussian model ``y ~ N(model(x), I)``: mean_n J_n^T J_n.

    Parameters are flattened in ``model.parameters()`` order (weight, then bias).
    """
    params = list(model.parameters())
    shapes = [p.shape for p in params]
    flat = torch.cat([p.detach().reshape(-1) for p in params])

    def f(theta):
        chunks, i = [], 0
        for s in shapes:
            n = s.numel()
            chunks.append(theta[i:i + n].reshape(s))
            i += n
        out = torch.func.functional_call(model, dict(zip([k for k, _ in model.named_parameters()],
                                                         chunks)), (x,))
        return out.reshape(x.shape[0], -1)

    jac = torch.autograd.functional.jacobian(f, flat, vectorize=True)  # [N, out, P]
    return torch.einsum("noi,noj->ij", jac, jac) / x.shape[0]


def _flat_grad(model: nn.Module) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in model.parameters()])


def _flat_params(model: nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()])


def _exact_gaussian_factors(opt: KFAC, out: torch.Tensor) -> None:
    """Fisher backward with exact statistics: G = sum_j e_j e_j^T = I (one pass per output)."""
    flat = out.reshape(out.shape[0], -1)
    with opt.fisher_backward():
        for j in range(flat.shape[1]):
            flat[:, j].mean().backward(retain_graph=True)


def _kfac_step(model, x, y, **kwargs) -> tuple[torch.Tensor, torch.Tensor, KFAC]:
    """One exact-statistics K-FAC step on 0.5 * ||model(x) - y||^2; returns (delta, grad, opt)."""
    settings = dict(lr=1.0, momentum=0.0, stat_decay=0.0, damping=1e-10, kl_clip=None,
                    inv_every=1, fisher_only=True)
    settings.update(kwargs)
    opt = KFAC(model, **settings)
    out = model(x)
    _exact_gaussian_factors(opt, out)
    opt.zero_grad()
    (0.5 * (out - y).pow(2).reshape(len(x), -1).sum(-1)).mean().backward()
    before, grad = _flat_params(model), _flat_grad(model)
    opt.step()
    return before - _flat_params(model), grad, opt


@pytest.mark.parametrize("bias", [True, False])
def test_linear_direction_is_exact_natural_gradient(bias):
    torch.manual_seed(0)
    model = nn.Linear(4, 3, bias=bias, dtype=DT)
    x = torch.randn(200, 4, dtype=DT) * torch.tensor([3.0, 1.0, 0.3, 1.0], dtype=DT) + 0.5
    y = torch.randn(200, 3, dtype=DT)
    fisher = _exact_fisher(model, x)
    delta, grad, _ = _kfac_step(model, x, y)
    exact = torch.linalg.solve(fisher, grad)
    assert torch.allclose(delta, exact, rtol=1e-6, atol=1e-9)
    # the test means something: the natural gradient is far from the plain gradient direction
    cos = torch.dot(exact, grad) / (exact.norm() * grad.norm())
    assert cos < 0.9


def test_conv_with_one_position_is_exact():
    """A conv whose kernel covers its input is a linear layer: K-FAC is exact (patch layout)."""
    torch.manual_seed(1)
    model = nn.Conv2d(2, 3, kernel_size=(3, 2), dtype=DT)
    scale = torch.linspace(0.2, 3.0, 12, dtype=DT).reshape(2, 3, 2)
    x = torch.randn(150, 2, 3, 2, dtype=DT) * scale
    y = torch.randn(150, 3, 1, 1, dtype=DT)
    fisher = _exact_fisher(model, x)
    delta, grad, opt = _kfac_step(model, x, y)
    assert opt.state[model.weight]["A"].shape == (2 * 3 * 2 + 1, 2 * 3 * 2 + 1)
    assert opt.state[model.weight]["G"].shape == (3, 3)
    assert torch.allclose(delta, torch.linalg.solve(fisher, grad), rtol=1e-6, atol=1e-9)


def test_large_factor_is_kept_diagonal():
    torch.manual_seed(7)
    model = nn.Linear(4, 3, dtype=DT)
    x = torch.randn(50, 4, dtype=DT) * 2 + 1
    y = torch.randn(50, 3, dtype=DT)
    delta, grad, opt = _kfac_step(model, x, y, max_dim=4)  # A is 5 x 5 > 4: diagonal; G = I
    assert opt.state[model.weight]["A"].shape == (5,) and opt.state[model.weight]["QA"] is None
    a_diag = torch.cat([x.pow(2).mean(0), torch.ones(1, dtype=DT)])
    grad_matrix = torch.cat([model.weight.grad, model.bias.grad[:, None]], dim=1)
    expected = grad_matrix / a_diag
    assert torch.allclose(delta, torch.cat([expected[:, :4].reshape(-1), expected[:, 4]]))


def test_kl_clip_bounds_the_step():
    torch.manual_seed(2)
    model = nn.Linear(5, 2, dtype=DT)
    x = torch.randn(100, 5, dtype=DT)
    fisher = _exact_fisher(model, x)  # = A (x) G exactly here
    damping, lr, kl_clip = 1e-3, 0.25, 1e-3
    damped = fisher + damping * torch.eye(len(fisher), dtype=DT)
    for target_scale, clipped in ((100.0, True), (1e-4, False)):
        m = copy.deepcopy(model)
        y = m(x).detach() + target_scale * torch.randn(100, 2, dtype=DT)
        delta, grad, opt = _kfac_step(m, x, y, lr=lr, damping=damping, kl_clip=kl_clip)
        kl = float(delta @ damped @ delta)  # = lr^2 scale^2 g . F^-1 g
        assert kl <= kl_clip * (1 + 1e-6)
        if clipped:
            assert opt.last_scale < 1 and kl == pytest.approx(kl_clip, rel=1e-6)
        else:
            assert opt.last_scale == 1.0
            assert torch.allclose(delta, lr * torch.linalg.solve(damped, grad), rtol=1e-6)


def test_conv_net_factors_finite_and_descent():
    """PackingNet (3x3 convs, 1x1 head, linear value head): shapes, finite direction, descent."""
    torch.manual_seed(3)
    net = PackingNet(EnvShape((4, 4, 4), buffer_size=2, rotations=1), "tiny").double()
    hm = torch.randint(0, 4, (32, 4, 4))
    buf = torch.randint(1, 4, (32, 2, 3))
    target = torch.randn(32, net.shape.num_actions, dtype=DT).softmax(-1)
    z = torch.rand(32, 1, dtype=DT) * 2 - 1

    def loss_fn(logits, value):
        return (-(target * logits.log_softmax(-1)).sum(-1)).mean() + (value - z).pow(2).mean()

    opt = KFAC(net, lr=0.05, momentum=0.0, fisher_only=True)
    logits, value = net(hm, buf)
    with opt.fisher_backward():  # ACKTR-style: actions sampled from the model, Gaussian value noise
        sampled = torch.distributions.Categorical(logits=logits.detach()).sample()
        fisher = -torch.distributions.Categorical(logits=logits).log_prob(sampled).mean()
        fisher = fisher + (value - (value.detach() + torch.randn_like(value))).pow(2).mean()
        fisher.backward(retain_graph=True)
    opt.zero_grad()
    loss = loss_fn(logits, value)
    loss.backward()
    grads = {p: p.grad.clone() for p in net.parameters()}
    before = {p: p.detach().clone() for p in net.parameters()}
    opt.step()
    first = net.policy_trunk[0]
    c = net.shape.in_channels
    assert opt.state[first.weight]["A"].shape == (c * 9 + 1, c * 9 + 1)
    assert opt.state[first.weight]["G"].shape == (8, 8)
    head = net.value_head
    assert opt.state[head.weight]["A"].shape == (8 * 16 + 1, 8 * 16 + 1)
    steps = {p: before[p] - p.detach() for p in net.parameters()}
    assert all(torch.isfinite(s).all() for s in steps.values())
    assert sum(float((steps[p] * grads[p]).sum()) for p in steps) > 0  # a descent direction
    with torch.no_grad():
        assert loss_fn(*net(hm, buf)) < loss


def test_reduces_a_simple_loss_with_defaults():
    torch.manual_seed(4)
    model = nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Linear(16, 1))
    x = torch.randn(128, 3)
    y = torch.sin(x.sum(-1, keepdim=True))
    opt = KFAC(model, fisher_only=True)  # Zhao's ACKTR defaults
    first = last = None
    for _ in range(60):
        out = model(x)
        with opt.fisher_backward():
            (0.5 * (out - (out.detach() + torch.randn_like(out))).pow(2)).mean().backward(
                retain_graph=True)
        opt.zero_grad()
        loss = (0.5 * (out - y).pow(2)).mean()
        loss.backward()
        opt.step()
        first = float(loss.detach()) if first is None else first
        last = float(loss.detach())
    assert last < 0.5 * first


def test_fisher_only_and_no_grad_gating():
    model = nn.Linear(3, 2)
    opt = KFAC(model, fisher_only=True)
    with torch.no_grad():
        model(torch.randn(4, 3))
    assert not opt._pending_a  # no-grad forwards record nothing
    model(torch.randn(4, 3)).sum().backward()  # not a Fisher backward: G not recorded
    with pytest.raises(RuntimeError, match="fisher_backward"):
        opt.step()
    opt.remove_hooks()
    model(torch.randn(4, 3))
    assert not opt._handles


def test_shared_module_called_twice():
    torch.manual_seed(5)
    trunk = nn.Linear(3, 4)
    heads = nn.ModuleList([trunk, nn.Linear(4, 1), nn.Linear(4, 2)])
    opt = KFAC(heads, lr=0.1)
    x = torch.randn(8, 3)
    loss = heads[1](trunk(x)).mean() + heads[2](trunk(x)).pow(2).mean()
    loss.backward()
    opt.step()
    assert opt.state[trunk.weight]["A"].shape == (4, 4)
    assert all(torch.isfinite(p).all() for p in heads.parameters())


def test_state_dict_round_trip():
    torch.manual_seed(6)
    model = nn.Sequential(nn.Linear(3, 5), nn.ReLU(), nn.Linear(5, 1))
    x, y = torch.randn(16, 3), torch.randn(16, 1)

    def one_step(m, o):
        o.zero_grad()
        ((m(x) - y) ** 2).mean().backward()
        o.step()

    opt = KFAC(model, inv_every=3)
    for _ in range(4):
        one_step(model, opt)
    twin = copy.deepcopy(model)
    twin_opt = KFAC(twin, inv_every=3)
    twin_opt.load_state_dict(opt.state_dict())
    assert twin_opt.steps == 4
    for _ in range(3):
        one_step(model, opt)
        one_step(twin, twin_opt)
    assert torch.equal(_flat_params(model), _flat_params(twin))


def test_bad_settings():
    with pytest.raises(ValueError, match="lr"):
        KFAC(nn.Linear(2, 2), lr=0.0)
    with pytest.raises(ValueError, match="groups"):
        KFAC(nn.Conv2d(4, 4, 3, groups=2))


def test_pause_statistics_records_nothing():
    model = torch.nn.Linear(3, 2)
    opt = KFAC(model)
    with opt.pause_statistics():
        model(torch.randn(5, 3)).sum().backward()
    assert not opt._pending_a and not opt._pending_g
    model(torch.randn(5, 3)).sum().backward()
    assert model in opt._pending_a and model in opt._pending_g


def test_channels_last_net_takes_the_same_step():
    """K-FAC reshapes conv weights, gradients and patches: the layout must not change the step."""
    torch.manual_seed(5)
    ref = PackingNet(EnvShape((4, 4, 4), buffer_size=2, rotations=1), "tiny").double()
    fast = copy.deepcopy(ref).set_precision(None, channels_last=True)
    assert fast.policy_trunk[0].weight.is_contiguous(memory_format=torch.channels_last)
    hm, buf = torch.randint(0, 4, (16, 4, 4)), torch.randint(1, 4, (16, 2, 3))
    target = torch.randn(16, ref.shape.num_actions, dtype=DT).softmax(-1)
    for net in (ref, fast):
        opt = KFAC(net, lr=0.05, momentum=0.9, fisher_only=True)
        for step in range(2):
            torch.manual_seed(10 + step)
            logits, value = net(hm, buf)
            with opt.fisher_backward():
                sampled = torch.distributions.Categorical(logits=logits.detach()).sample()
                (-torch.distributions.Categorical(logits=logits).log_prob(sampled).mean()
                 ).backward(retain_graph=True)
            opt.zero_grad()
            ((-(target * logits.log_softmax(-1)).sum(-1)).mean() + value.pow(2).mean()).backward()
            opt.step()
    for (name, p), q in zip(ref.named_parameters(), fast.parameters()):
        assert torch.allclose(p, q, rtol=1e-9, atol=1e-12), name
    assert fast.policy_trunk[0].weight.is_contiguous(memory_format=torch.channels_last)
