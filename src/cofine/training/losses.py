"""Training losses over option logits: UA (cross-entropy), CoFine (eq. 3-4), UI (ConfTr).

Every loss takes option logits ``(B, K)`` (the answer position only, see
``cofine.scoring.option_logits``), integer targets ``(B,)`` and the conformal threshold δ, and
returns ``(total, terms)`` where ``terms`` holds detached 0-d tensors for logging: ``ce`` (always),
``cp`` / ``ui`` (the method's own term), ``in_set`` (fraction with p_y ≥ δ), ``set_size`` (mean
|C| = #{a : p_a ≥ δ}, eq. 1), ``singleton`` (fraction with |C| = 1) and ``acc`` (top-1 accuracy).
Probabilities are computed in fp32 whatever the dtype of the logits. ``optimal`` (B, K) bool, when given
(``labels: optimal_set``), replaces the one right option by the set O(t) of optimal ones (see
:func:`set_terms`). Rows of one batch may offer
different numbers of options: a row's logits after its own K are −inf (``cofine.scoring.row_option_ids``),
so those options get probability 0, are never in a set (even at δ = 0) and are never the rival.

Example:
    >>> import torch
    >>> logits = torch.tensor([[2.0, 0.5, float("-inf")], [0.1, 0.2, 1.5]])  # K = 2 and K = 3
    >>> total, terms = make_loss("cofine", lam=0.1)(logits, torch.tensor([0, 2]), 0.2)
    >>> round(float(terms["set_size"]), 3)
    1.0
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cofine.actions import LABEL_KINDS
from cofine.errors import CofineError

METHODS = ("ua", "cofine", "ui")
LABELS = LABEL_KINDS  # one right option per step, or the optimal set O(t)
PSI_KINDS = ("hard", "sigmoid")


DEFAULT_LAMBDA = 0.1  # λ of cofine and ui when none is given (Appendix B)


def check_lambda(lam: float) -> float:
    """λ as a float; CofineError unless λ ≥ 0 (eq. 3 uses λ > 0, UA is λ = 0; NaN is refused)."""
    lam = float(lam)
    if not lam >= 0.0:  # also rejects NaN
        raise CofineError(f"lambda must be >= 0 (eq. 3 uses λ > 0, UA is λ = 0), got {lam}; pass e.g. --lambda 0.1")
    return lam


def check_psi(psi: str) -> str:
    """``psi`` if it is one of PSI_KINDS (the CoFine gate ψ), else CofineError naming method.psi."""
    if psi not in PSI_KINDS:
        raise CofineError(f"method.psi must be one of {', '.join(PSI_KINDS)}, got {psi!r}")
    return psi


def check_method(name: str, lam: float | None = None, psi: str = "hard") -> float:
    """Check a method choice before any model loads and return its λ (``lam=None``: the method's default).

    ``name`` must be one of METHODS, ``psi`` one of PSI_KINDS, λ ≥ 0, and UA is the λ = 0 baseline
    (0.0 by default, any other λ is refused); cofine and ui default to DEFAULT_LAMBDA.
    """
    if name not in METHODS:
        raise CofineError(f"unknown method.name {name!r}; choose one of {', '.join(METHODS)}")
    if lam is not None:
        lam = check_lambda(lam)
    if name == "ua" and lam not in (None, 0.0):
        raise CofineError(f"method ua is the λ = 0 baseline, got lambda {lam}; drop --lambda or use --method cofine")
    check_psi(psi)
    if lam is None:
        return 0.0 if name == "ua" else DEFAULT_LAMBDA
    return lam


def _present(logits: Tensor) -> Tensor | None:
    """(B, K) bool: which options each row offers (logit > −inf); None when every row offers all K."""
    present = logits > float("-inf")
    return None if bool(present.all()) else present


def _prob_stats(probs: Tensor, targets: Tensor, delta: float | Tensor, present: Tensor | None,
                optimal: Tensor | None = None) -> dict[str, Tensor]:
    """Set statistics of C = {a : p_a ≥ δ} (eq. 1) for logging; probs (B, K), targets (B,). With ``optimal``
    (B, K) the truth is the set: ``in_set`` = C holds an optimal action, ``acc`` = the top-1 is optimal."""
    with torch.no_grad():
        in_set = probs >= delta  # (B, K)
        if present is not None:
            in_set = in_set & present
        size = in_set.sum(dim=1).float()  # (B,)
        if optimal is None:
            p_y = probs.gather(1, targets[:, None]).squeeze(1)  # (B,)
            hit = probs.argmax(dim=1) == targets
        else:
            p_y = probs.masked_fill(~optimal, -1.0).max(dim=1).values  # (B,) the best optimal action
            hit = optimal.gather(1, probs.argmax(dim=1)[:, None]).squeeze(1)
        return {
            "in_set": (p_y >= delta).float().mean(),
            "set_size": size.mean(),
            "singleton": (size == 1).float().mean(),
            "acc": hit.float().mean(),
        }


def set_terms(logits: Tensor, optimal: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """With set-valued truth O (``optimal``, (B, K) bool, ≥ 1 per row): the set cross-entropy
    −(1/B) Σ log Σ_{a∈O} p_a, p_y = max_{a∈O} p_a (the best optimal action) and p_max = max_{a∉O} p_a (the
    strongest non-optimal rival, 0 when every option is optimal). The best member, not the set's mass, is
    CoFine's p_y: C(t) holds an optimal action exactly when max_{a∈O} p_a ≥ δ, so the gate ψ(p_y, δ) keeps
    its meaning (the truth is covered) and [p_max − δ]₊ pushes the non-optimal actions out of C(t), which
    is what lets the planner act alone (every member optimal)."""
    if not bool(optimal.any(dim=1).all()):
        raise CofineError("a training step has an empty optimal set; regenerate the dataset")
    logits = logits.float()
    ce = (logits.logsumexp(dim=1) - logits.masked_fill(~optimal, float("-inf")).logsumexp(dim=1)).mean()
    probs = logits.softmax(dim=1)
    p_y = probs.masked_fill(~optimal, -1.0).max(dim=1).values
    p_max = probs.masked_fill(optimal, 0.0).max(dim=1).values
    return ce, p_y, p_max


def _rival(probs: Tensor, targets: Tensor) -> tuple[Tensor, Tensor]:
    """p_y = g(y|ℓ) and p_max = max_{a≠y} g(a|ℓ) over the row's own options (Alg. 2 line 6); both (B,)."""
    p_y = probs.gather(1, targets[:, None]).squeeze(1)  # (B,)
    others = probs.masked_fill(F.one_hot(targets, probs.shape[1]).bool(), float("-inf"))  # (B, K)
    return p_y, others.max(dim=1).values  # an absent option has p = 0, so it never beats a present one


class CrossEntropy(nn.Module):
    """Uncertainty-agnostic baseline (UA, §4.1): L = L_CE = −(1/B) Σ_j log g(y_j | ℓ_j).

    Equals eq. (3) with λ = 0; δ is only used for the logged set statistics.
    """

    name = "ua"

    def forward(self, logits: Tensor, targets: Tensor, delta: float | Tensor,
                optimal: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        logits = logits.float()  # (B, K)
        ce = F.cross_entropy(logits, targets) if optimal is None else set_terms(logits, optimal)[0]
        probs = logits.softmax(dim=1)  # (B, K)
        return ce, {"ce": ce.detach(), **_prob_stats(probs.detach(), targets, delta, _present(logits), optimal)}


class CoFineLoss(nn.Module):
    """CoFineLLM loss, eq. (3)-(4) and Alg. 2 lines 6-8: L = L_CE + λ·L_CP with

    L_CP = (1/|B|) Σ_{(ℓ,y)∈B} ψ(p_y, δ) · [p_max − δ]₊,

    p_y = g(y|ℓ), p_max = max_{a≠y} g(a|ℓ) (the strongest rival), [x]₊ = max(x, 0).
    ``psi="hard"``: ψ = 1(p_y ≥ δ), a constant gate (Appendix B): the gradient flows only through
    [p_max − δ]₊. ``psi="sigmoid"``: ψ = σ(T (p_y − δ)) (§3.2), differentiable, → the indicator
    as T → ∞. L_CP is zero when y ∉ C (hard ψ) or when C is the singleton {y} (p_max < δ).
    """

    name = "cofine"

    def __init__(self, lam: float = DEFAULT_LAMBDA, psi: str = "hard", temperature: float = 50.0):
        super().__init__()
        self.lam = check_lambda(lam)
        check_psi(psi)
        if psi == "sigmoid" and not temperature > 0:
            raise CofineError(f"method.temperature must be > 0 for psi=sigmoid, got {temperature}")
        self.psi = psi
        self.temperature = float(temperature)

    def forward(self, logits: Tensor, targets: Tensor, delta: float | Tensor,
                optimal: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        logits = logits.float()  # (B, K)
        probs = logits.softmax(dim=1)  # (B, K)
        if optimal is None:
            ce = F.cross_entropy(logits, targets)
            p_y, p_max = _rival(probs, targets)  # (B,), (B,)
        else:  # set-valued truth: see set_terms
            ce, p_y, p_max = set_terms(logits, optimal)
        if self.psi == "hard":
            gate = (p_y >= delta).float().detach()  # (B,)
        else:
            gate = torch.sigmoid(self.temperature * (p_y - delta))  # (B,)
        cp = (gate * torch.relu(p_max - delta)).mean()
        total = ce + self.lam * cp
        return total, {"ce": ce.detach(), "cp": cp.detach(),
                       **_prob_stats(probs.detach(), targets, delta, _present(logits), optimal)}


class ConfTrLoss(nn.Module):
    """Uncertainty-informed baseline (UI, §4.1; ConfTr, Stutz et al. 2022):

    C_k = σ((p_k − δ)/β),  L_UI = log((1 − C_y) + Σ_{k≠y} C_k + λ·max(0, Σ_k C_k − 1)),

    averaged over the batch, β = 0.1. No cross-entropy term: when p_k is near 0 or 1, C_k saturates
    and the gradient vanishes (the failure mode reported in §4.2). ``ce`` is logged, not optimised.
    """

    name = "ui"

    def __init__(self, lam: float = DEFAULT_LAMBDA, beta: float = 0.1):
        super().__init__()
        self.lam = check_lambda(lam)
        if not beta > 0:
            raise CofineError(f"method.beta must be > 0, got {beta}; the paper uses 0.1")
        self.beta = float(beta)

    def forward(self, logits: Tensor, targets: Tensor, delta: float | Tensor,
                optimal: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        if optimal is not None:
            raise CofineError("labels: optimal_set trains ua and cofine; ui (ConfTr) has no set-valued form here")
        logits = logits.float()  # (B, K)
        probs = logits.softmax(dim=1)  # (B, K)
        present = _present(logits)
        soft = torch.sigmoid((probs - delta) / self.beta)  # (B, K) soft membership C_k
        if present is not None:
            soft = soft * present  # an option a row does not offer is in no set
        onehot = F.one_hot(targets, probs.shape[1]).float()  # (B, K)
        c_y = (soft * onehot).sum(dim=1)  # (B,)
        rivals = (soft * (1.0 - onehot)).sum(dim=1)  # (B,)
        size_pen = torch.relu(soft.sum(dim=1) - 1.0)  # (B,)
        inner = (1.0 - c_y) + rivals + self.lam * size_pen  # (B,)
        ui = torch.log(inner.clamp_min(1e-12)).mean()
        with torch.no_grad():
            ce = F.cross_entropy(logits, targets)
        return ui, {"ce": ce, "ui": ui.detach(), **_prob_stats(probs.detach(), targets, delta, present)}


def make_loss(
    method: str, lam: float | None = None, psi: str = "hard", temperature: float = 50.0, beta: float = 0.1
) -> nn.Module:
    """The loss module of ``method`` (ua | cofine | ui); ``lam=None`` means the method's default.

    Bad choices fail as in :func:`check_method` (unknown method, λ < 0, UA with λ ≠ 0, unknown ψ).
    """
    lam = check_method(method, lam, psi)
    if method == "ua":
        return CrossEntropy()
    if method == "cofine":
        return CoFineLoss(lam, psi=psi, temperature=temperature)
    return ConfTrLoss(lam, beta=beta)
