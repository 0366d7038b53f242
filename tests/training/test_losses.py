"""Losses (UA, CoFine eq. 3-4, UI/ConfTr) against hand computations on literal probability tables."""

import math

import pytest
import torch
import torch.nn.functional as F

from cofine.errors import CofineError
from cofine.training.losses import CoFineLoss, ConfTrLoss, CrossEntropy, check_method, make_loss

# rows: A = y in set with a rival in set; B = y outside the set; C = singleton {y}; D = y in a 3-set
TABLE = [
    [0.50, 0.30, 0.10, 0.05, 0.03, 0.02],
    [0.10, 0.60, 0.20, 0.05, 0.03, 0.02],
    [0.90, 0.05, 0.02, 0.01, 0.01, 0.01],
    [0.25, 0.23, 0.22, 0.10, 0.10, 0.10],
]
TARGETS = [0, 0, 0, 2]
DELTA = 0.2


def logits_of(table, requires_grad=False):
    z = torch.tensor(table, dtype=torch.float64).log().float()
    return z.requires_grad_(requires_grad)


def test_cross_entropy_value_and_stats():
    loss, terms = CrossEntropy()(logits_of(TABLE), torch.tensor(TARGETS), DELTA)
    expected = -(math.log(0.5) + math.log(0.1) + math.log(0.9) + math.log(0.22)) / 4
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    # sets at δ=0.2: {0,1}, {1,2}, {0}, {0,1,2}
    assert terms["set_size"].item() == pytest.approx((2 + 2 + 1 + 3) / 4)
    assert terms["in_set"].item() == pytest.approx(3 / 4)
    assert terms["singleton"].item() == pytest.approx(1 / 4)
    assert terms["acc"].item() == pytest.approx(2 / 4)  # rows A and C; B argmax 1, D argmax 0 != 2


def test_cofine_hard_value():
    lam = 0.1
    loss, terms = CoFineLoss(lam)(logits_of(TABLE), torch.tensor(TARGETS), DELTA)
    # A: p_max 0.30 -> 0.10 ; B: y out -> 0 ; C: singleton -> 0 ; D: p_y 0.22 in, p_max 0.25 -> 0.05
    cp = (0.10 + 0.0 + 0.0 + 0.05) / 4
    ce = -(math.log(0.5) + math.log(0.1) + math.log(0.9) + math.log(0.22)) / 4
    assert terms["cp"].item() == pytest.approx(cp, rel=1e-4)
    assert terms["ce"].item() == pytest.approx(ce, rel=1e-5)
    assert loss.item() == pytest.approx(ce + lam * cp, rel=1e-5)


def test_cofine_sigmoid_value():
    T = 10.0
    _, terms = CoFineLoss(0.1, psi="sigmoid", temperature=T)(logits_of(TABLE), torch.tensor(TARGETS), DELTA)

    def sig(x):
        return 1 / (1 + math.exp(-x))

    rows = [(0.5, 0.3), (0.1, 0.6), (0.9, 0.05), (0.22, 0.25)]
    cp = sum(sig(T * (py - DELTA)) * max(pm - DELTA, 0.0) for py, pm in rows) / 4
    assert terms["cp"].item() == pytest.approx(cp, rel=1e-4)


def cp_grad(loss_fn, table, targets, delta):
    """Gradient of λ·L_CP w.r.t. the logits (total minus cross-entropy), (B, 6)."""
    z = logits_of(table, requires_grad=True)
    total, _ = loss_fn(z, torch.tensor(targets), delta)
    (g_total,) = torch.autograd.grad(total, z)
    z2 = logits_of(table, requires_grad=True)
    (g_ce,) = torch.autograd.grad(F.cross_entropy(z2, torch.tensor(targets)), z2)
    return g_total - g_ce


def test_cp_gradient_zero_outside_set_and_for_singletons():
    g = cp_grad(CoFineLoss(1.0), TABLE, TARGETS, DELTA)  # (4, 6)
    assert torch.allclose(g[1], torch.zeros(6), atol=1e-7)  # y not in the set
    assert torch.allclose(g[2], torch.zeros(6), atol=1e-7)  # singleton {y}
    assert g[0].abs().max() > 1e-3  # both in the set: gradient present
    # cp term alone is zero too when every row is outside/singleton
    _, terms = CoFineLoss(1.0)(logits_of(TABLE[1:3]), torch.tensor(TARGETS[1:3]), DELTA)
    assert terms["cp"].item() == 0.0


def test_cp_gradient_pushes_rival_down_and_true_up():
    row = [TABLE[0]]
    g = cp_grad(CoFineLoss(1.0), row, [0], DELTA)[0]  # (6,)
    assert g[1] > 0  # rival logit: descent lowers it
    assert g[0] < 0  # true logit: descent raises it
    z = logits_of(row) - 0.5 * g  # one descent step on the CP part only
    p = z.softmax(dim=1)[0]
    assert p[1] < 0.30 and p[0] > 0.50


def test_cp_hard_gate_gradient_only_through_relu():
    # hard ψ: gradient of the CP part w.r.t. the true logit comes from p_max only (via softmax coupling)
    p = torch.tensor(TABLE[0], dtype=torch.float64)
    g = cp_grad(CoFineLoss(1.0), [TABLE[0]], [0], DELTA)[0].double()
    # d p_max / d z_j = p_max (1[j = rival] - p_j); divided by B = 1
    expected = -p[1] * p
    expected[1] += p[1]
    assert torch.allclose(g, expected, atol=1e-5)


def test_ui_value_by_hand():
    lam, beta = 0.5, 0.1
    loss, terms = ConfTrLoss(lam, beta)(logits_of(TABLE), torch.tensor(TARGETS), DELTA)

    def sig(x):
        return 1 / (1 + math.exp(-x))

    vals = []
    for row, y in zip(TABLE, TARGETS, strict=True):
        c = [sig((pk - DELTA) / beta) for pk in row]
        inner = (1 - c[y]) + sum(ck for k, ck in enumerate(c) if k != y) + lam * max(0.0, sum(c) - 1)
        vals.append(math.log(inner))
    assert loss.item() == pytest.approx(sum(vals) / 4, rel=1e-4)
    assert terms["ui"].item() == pytest.approx(loss.item())
    assert "ce" in terms


def ui_and_ce_grad_norms(row, y, delta):
    z = logits_of([row], requires_grad=True)
    loss, _ = ConfTrLoss(0.1)(z, torch.tensor([y]), delta)
    (g_ui,) = torch.autograd.grad(loss, z)
    z2 = logits_of([row], requires_grad=True)
    (g_ce,) = torch.autograd.grad(F.cross_entropy(z2, torch.tensor([y])), z2)
    return g_ui.norm().item(), g_ce.norm().item()


def test_ui_saturates_on_confident_wrong_predictions():
    confident_wrong = [0.995, 0.001, 0.001, 0.001, 0.001, 0.001]
    ui, ce = ui_and_ce_grad_norms(confident_wrong, 1, 0.5)
    assert ce > 1.0
    assert ui < 1e-2 * ce  # near-flat landscape (§4.2)
    uncertain = [0.3, 0.25, 0.15, 0.1, 0.1, 0.1]
    ui_u, _ = ui_and_ce_grad_norms(uncertain, 1, 0.2)
    assert ui_u > 100 * ui  # the same loss does learn where p is not saturated


def test_bad_hyper_parameters():
    with pytest.raises(CofineError, match="lambda must be >= 0"):
        CoFineLoss(-0.1)
    with pytest.raises(CofineError, match="lambda must be >= 0"):
        make_loss("ui", -1.0)
    with pytest.raises(CofineError, match="λ = 0 baseline"):
        make_loss("ua", 0.3)
    with pytest.raises(CofineError, match="unknown method"):
        make_loss("conftr")
    with pytest.raises(CofineError, match="psi"):
        CoFineLoss(0.1, psi="soft")
    with pytest.raises(CofineError, match="beta"):
        ConfTrLoss(0.1, beta=0.0)
    assert isinstance(make_loss("ua", 0.0), CrossEntropy)
    assert make_loss("cofine").lam == pytest.approx(0.1)


def test_check_method_resolves_the_default_lambda_and_refuses_what_make_loss_refuses():
    assert check_method("ua") == 0.0 and check_method("ua", 0) == 0.0
    assert check_method("cofine") == pytest.approx(0.1) and check_method("ui", 0.3) == pytest.approx(0.3)
    for args, match in (
        (("sgd",), "unknown method.name 'sgd'; choose one of ua, cofine, ui"),
        (("cofine", float("nan")), "lambda must be >= 0"),
        (("ua", 0.2), "λ = 0 baseline"),
        (("cofine", 0.1, "soft"), "method.psi must be one of hard, sigmoid"),
    ):
        with pytest.raises(CofineError, match=match):
            check_method(*args)
        with pytest.raises(CofineError, match=match):
            make_loss(*args)


def test_bf16_logits_are_computed_in_fp32():
    z = logits_of(TABLE).bfloat16()
    loss, _ = CrossEntropy()(z, torch.tensor(TARGETS), DELTA)
    assert loss.dtype == torch.float32


@pytest.mark.parametrize("method", ["ua", "cofine", "ui"])
def test_a_batch_of_mixed_k_equals_each_row_at_its_own_width(method):
    """K = 2, 4, 6, 17 in one batch (−inf after a row's K): the loss, its gradient and the set statistics
    equal the mean of each row computed alone over its own options; at δ = 0 a set holds exactly K."""
    ks = [2, 4, 6, 17]
    gen = torch.Generator().manual_seed(0)
    rows = [torch.randn(k, generator=gen) for k in ks]
    targets = torch.tensor([1, 3, 0, 16])
    loss = make_loss(method, lam=None if method == "ua" else 0.5)
    padded = torch.full((4, 17), float("-inf"))
    for r, x in enumerate(rows):
        padded[r, : len(x)] = x
    padded.requires_grad_(True)
    for delta in (0.0, 0.15):
        total, terms = loss(padded, targets, delta)
        alone = [loss(x[None, :].clone().requires_grad_(True), targets[r : r + 1], delta) for r, x in enumerate(rows)]
        torch.testing.assert_close(total, torch.stack([a[0] for a in alone]).mean())
        for key in ("set_size", "in_set", "singleton", "acc"):
            torch.testing.assert_close(terms[key], torch.stack([a[1][key] for a in alone]).mean())
        if delta == 0.0:
            assert float(terms["set_size"]) == sum(ks) / 4  # every offered option, and no other
    (grad,) = torch.autograd.grad(loss(padded, targets, 0.15)[0], padded)
    assert torch.isfinite(grad).all() and (grad[0, 2:] == 0).all()  # no gradient to options a row lacks
