"""One CoFine step on the real embedded Gemma 3 270M (bf16 base + autocast where supported)."""

import pytest
import torch

pytestmark = pytest.mark.model


def test_one_step_on_the_embedded_model_moves_only_the_adapter():
    from cofine.envs import generate_dataset
    from cofine.prompts import episodes_from_records
    from cofine.scoring import encode_prompts, load_model, pad_batch
    from cofine.training.data import build_pairs
    from cofine.training.lora import OptionHead, add_lora, autocast, trainable_state
    from cofine.training.losses import CoFineLoss

    recs, _ = generate_dataset("babyai", "train", 2, seed=5, workers=1, progress=False)
    loaded = load_model(None)
    model = add_lora(loaded.model, 16, 128, 0.0, ["q_proj", "k_proj", "v_proj", "o_proj"], seed=0)
    pairs = build_pairs(episodes_from_records(recs, "compact"), lambda ps, ks: encode_prompts(loaded.tokenizer, ps, loaded.answer_prefix))
    ids, mask = pad_batch(pairs.input_ids[:4], loaded.tokenizer.pad_token_id)  # (4, T)
    y = torch.as_tensor(pairs.targets[:4])
    head = OptionHead(model, loaded.option_ids)
    frozen = {n: p.detach().clone() for n, p in model.named_parameters() if "layers.0.self_attn.q_proj.base" in n}
    before = trainable_state(model)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=5e-5)
    with autocast(loaded.device, loaded.dtype):
        logits = head(ids, mask)  # (4, 6)
    loss, terms = CoFineLoss(0.1)(logits, y, 0.05)
    loss.backward()
    opt.step()
    assert torch.isfinite(loss) and 0 < terms["ce"].item() < 20
    after = trainable_state(model)
    assert any(not torch.equal(before[k], after[k]) for k in before if "lora_B" in k)
    assert all(torch.equal(p, frozen[n]) for n, p in model.named_parameters() if n in frozen) and frozen
