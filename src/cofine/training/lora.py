"""LoRA adapters on a frozen base (§4.1 "Models and Training Setup", Appendix B: r = 16, scaling 128).

The base weights keep the dtype the scoring layer loaded them in (bf16 on bf16-capable CPUs/GPUs,
else fp32) and are frozen; the adapter weights are fp32 master weights. The forward pass runs under
bf16 autocast when the base is bf16 (see :func:`autocast`), so the adapter matmuls run in bf16 too
while Adam updates fp32 values.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from cofine.errors import CofineError


def add_lora(
    model: nn.Module,
    r: int,
    alpha: int,
    dropout: float,
    targets: list[str],
    seed: int,
    layers: list[int] | None = None,
) -> nn.Module:
    """Wrap ``model`` with peft LoRA on ``targets`` (in decoder ``layers`` only, all if None); only the
    adapter is trainable (fp32)."""
    from peft import LoraConfig, get_peft_model

    names = {n.rsplit(".", 1)[-1] for n, _ in model.named_modules()}
    missing = [t for t in targets if t not in names]
    if missing:
        raise CofineError(
            f"lora.targets {missing} are not modules of this model; pick among e.g. "
            f"{', '.join(sorted(n for n in names if n.endswith('_proj')))}"
        )
    for p in model.parameters():
        p.requires_grad_(False)
    torch.manual_seed(seed)  # LoRA A is initialised randomly: same seed → same initial adapter
    cfg = LoraConfig(
        r=r,
        lora_alpha=alpha,
        lora_dropout=dropout,
        target_modules=list(targets),
        bias="none",
        task_type="CAUSAL_LM",
        layers_to_transform=list(layers) if layers is not None else None,
    )
    peft_model = get_peft_model(model, cfg)
    for p in trainable_parameters(peft_model):
        p.data = p.data.float()
    return peft_model


def load_init_adapter(model: nn.Module, adapter: str, base_identity: str, adapted_layers: list[int] | None) -> None:
    """Copy a saved adapter's LoRA weights into ``model`` (a warm start); refuses another base model,
    another set of adapted layers or another LoRA layout, naming the adapter and the fix."""
    from pathlib import Path

    from peft import set_peft_model_state_dict
    from safetensors.torch import load_file

    path = Path(adapter)
    weights, meta_path = path / "adapter_model.safetensors", path / "cofine_adapter.json"
    fix = "pass the adapter/ folder of a finished `cofine train` run with the same model and lora.* keys"
    from cofine.io import read_json_object

    try:
        state = load_file(str(weights))
    except (OSError, ValueError) as e:
        raise CofineError(f"init_adapter {adapter}: cannot read {weights.name} / {meta_path.name} ({e}); {fix}") from None
    meta = read_json_object(meta_path, f"init_adapter {adapter}: cannot read", fix)
    if meta.get("base_model") != base_identity or meta.get("adapted_layers") != adapted_layers:
        raise CofineError(
            f"init_adapter {adapter} was trained for {meta.get('base_model')} on layers {meta.get('adapted_layers')}, "
            f"not {base_identity} on layers {adapted_layers}; {fix}"
        )
    own = {n for n, p in model.named_parameters() if p.requires_grad}
    try:
        result = set_peft_model_state_dict(model, state)
    except RuntimeError:  # shape mismatch: another rank
        raise CofineError(f"init_adapter {adapter} has another LoRA layout (r, targets) than this run; {fix}") from None
    missing = [k for k in result.missing_keys if k in own]
    if missing or result.unexpected_keys or len(state) != len(own):
        raise CofineError(f"init_adapter {adapter} has another LoRA layout (r, targets) than this run; {fix}")
    for p in trainable_parameters(model):
        p.data = p.data.float()


def trainable_parameters(model: nn.Module) -> list[nn.Parameter]:
    return [p for p in model.parameters() if p.requires_grad]


def trainable_state(model: nn.Module) -> dict[str, torch.Tensor]:
    """Copies of the trainable (adapter) tensors by parameter name."""
    return {n: p.detach().cpu().clone() for n, p in model.named_parameters() if p.requires_grad}


def load_trainable_state(model: nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    params = {n: p for n, p in model.named_parameters() if p.requires_grad}
    if set(params) != set(state):
        raise CofineError(f"checkpoint {source} does not match this model's LoRA layout; start a new run (--overwrite)")
    with torch.no_grad():
        for n, p in params.items():
            p.copy_(state[n].to(p.device, p.dtype))


def autocast(device: torch.device, dtype: torch.dtype) -> contextlib.AbstractContextManager:
    """bf16 autocast when the base runs in bf16, else a no-op (fp32 everywhere)."""
    if dtype == torch.bfloat16:
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


class OptionHead(nn.Module):
    """``forward(inputs, attention_mask[, option_ids]) -> (B, K)`` option logits; the module DDP wraps.

    ``inputs`` are token ids (B, T), or with ``split`` = N > 0 the cached hidden states (B, T, H)
    entering layer N (only layers N..L−1 run, cofine.scoring.prefix). Calling the scorer's functions
    through this module (rather than on submodules of the model) keeps DDP's gradient hooks in the path.
    ``option_ids`` are the batch's options, (K,) or per row (B, K) (``cofine.scoring.row_option_ids``);
    by default the ones given at construction.
    """

    def __init__(self, model: nn.Module, option_ids: torch.Tensor, split: int = 0):
        super().__init__()
        self.model = model
        self.split = split
        self.register_buffer("option_ids", option_ids.clone(), persistent=False)

    def forward(
        self, inputs: torch.Tensor, attention_mask: torch.Tensor, option_ids: torch.Tensor | None = None
    ) -> torch.Tensor:
        from cofine.scoring import option_logits
        from cofine.scoring.prefix import prefix_option_logits

        ids = self.option_ids if option_ids is None else option_ids.to(self.option_ids.device)
        if self.split:
            return prefix_option_logits(self.model, inputs, attention_mask, ids, self.split)  # (B, K)
        return option_logits(self.model, inputs, attention_mask, ids)  # (B, K)


def lr_factor(step: int, total: int, warmup: int, schedule: str) -> float:
    """Multiplier of optim.lr at optimiser step ``step`` (0-based) of ``total``: linear warm-up over
    ``warmup`` steps, then constant or cosine decay to 0. A pure function of the step, so a resumed
    run sets the same learning rates as an uninterrupted one without scheduler state."""
    import math

    if warmup and step < warmup:
        return (step + 1) / warmup
    if schedule == "cosine":
        span = max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(step - warmup, span) / span))
    return 1.0
