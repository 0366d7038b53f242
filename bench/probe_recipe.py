"""The recipe probe behind docs/training.md's "CPU recipe" rows: held-out top-1 of
LoRA on the top decoder layers over cached frozen-layer activations, as a bare loop.

It was written before ``cofine.scoring.prefix`` and ``lora.top_layers`` existed and is kept unchanged
so that its rows can be reproduced exactly; the product's own view of the same thing is
``bench/bench_learning.py`` (the real training loop, M_cal metrics per epoch). Differences from the loop:
AdamW (weight decay 0) with a 30-step warm-up and cosine decay, LoRA on all seven linear layers of the
top layers, validation on ``--nval`` scenarios of the val split every ``--eval_every`` steps; the
printed ``train_s`` is the wall clock since training started, evaluations included.

    NT=1 python bench/probe_recipe.py --style focus --split 14 --ntrain 200 --nval 40 --steps 800 --bs 8 --lr 3e-4
"""

import argparse
import contextlib
import math
import os
import time

import numpy as np
import torch
from torch import nn

from cofine.envs import generate_dataset
from cofine.prompts import episodes_from_records
from cofine.scoring import encode_prompts, load_model, pad_batch
from cofine.training.data import build_pairs

torch.set_num_threads(int(os.environ.get("NT", "2")))
ap = argparse.ArgumentParser()
ap.add_argument("--split", type=int, default=14)
ap.add_argument("--ntrain", type=int, default=300)
ap.add_argument("--nval", type=int, default=60)
ap.add_argument("--lr", type=float, default=3e-4)
ap.add_argument("--steps", type=int, default=600)
ap.add_argument("--bs", type=int, default=8)
ap.add_argument("--mode", default="lora")
ap.add_argument("--r", type=int, default=16)
ap.add_argument("--alpha", type=int, default=128)
ap.add_argument("--style", default="compact")
ap.add_argument("--eval_every", type=int, default=100)
a = ap.parse_args()


class Skip(nn.Module):
    def forward(self, hidden_states, *args, **kw):
        return hidden_states


loaded = load_model(None)
model = loaded.model
dec = model.get_decoder()
L = len(dec.layers)


def prompts(split, n, seed):
    recs, _ = generate_dataset("babyai", split, n, seed=seed, workers=1, progress=False)
    return build_pairs(episodes_from_records(recs, a.style), lambda ps, ks: encode_prompts(loaded.tokenizer, ps, " "))


tr = prompts("train", a.ntrain, 0)
va = prompts("val", a.nval, 0)
print("pairs", len(tr), len(va), "mean len", np.mean([len(s) for s in tr.input_ids]), flush=True)
orig = list(dec.layers)


@contextlib.contextmanager
def skipping(lo, hi):
    for i in range(lo, hi):
        dec.layers[i] = Skip()
    try:
        yield
    finally:
        for i in range(lo, hi):
            dec.layers[i] = orig[i]


def prefix(pairs):
    out = [None] * len(pairs)
    grab = {}
    h = orig[a.split - 1].register_forward_hook(lambda m, i, o: grab.__setitem__("h", o))
    order = np.argsort([-len(s) for s in pairs.input_ids])
    with skipping(a.split, L), torch.inference_mode():
        for k in range(0, len(order), 16):
            b = order[k : k + 16]
            ids, mask = pad_batch([pairs.input_ids[i] for i in b], 0)
            dec(input_ids=ids, attention_mask=mask, use_cache=False)
            for j, i in enumerate(b):
                out[i] = grab["h"][j, : len(pairs.input_ids[i])].clone()
    h.remove()
    return out


t = time.time()
ptr = prefix(tr)
tp = time.time() - t
pva = prefix(va)
print(f"prefix {tp:.1f}s for {len(tr)} = {len(tr) / tp:.1f} prompts/s", flush=True)
# replace bottom layers permanently
for i in range(a.split):
    dec.layers[i] = Skip()
for p in model.parameters():
    p.requires_grad_(False)
if a.mode == "lora":
    from peft import LoraConfig, get_peft_model

    cfg = LoraConfig(
        r=a.r,
        lora_alpha=a.alpha,
        target_modules=["q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"],
        layers_to_transform=list(range(a.split, L)),
    )
    torch.manual_seed(0)
    model = get_peft_model(model, cfg)
    for p in model.parameters():
        if p.requires_grad:
            p.data = p.data.float()
    dec = model.get_decoder()
else:
    for i in range(a.split, L):
        for p in orig[i].parameters():
            p.data = p.data.float()
            p.requires_grad_(True)
params = [p for p in model.parameters() if p.requires_grad]
print("trainable", sum(p.numel() for p in params), flush=True)
opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=0.0)
sched = torch.optim.lr_scheduler.LambdaLR(
    opt, lambda s: min(1, (s + 1) / 30) * 0.5 * (1 + math.cos(math.pi * min(s, a.steps) / a.steps))
)
head = model.get_output_embeddings()
W = head.weight[loaded.option_ids.cpu()].detach()
cap = model.config.final_logit_softcapping


def logits(hs):
    T = max(x.shape[0] for x in hs)
    B = len(hs)
    x = torch.zeros(B, T, hs[0].shape[1], dtype=torch.bfloat16)
    m = torch.zeros(B, T, dtype=torch.long)
    for j, h in enumerate(hs):
        x[j, : len(h)] = h
        m[j, : len(h)] = 1
    with torch.autocast("cpu", dtype=torch.bfloat16):
        o = dec(inputs_embeds=x, attention_mask=m, use_cache=False).last_hidden_state
        last = m.sum(1) - 1
        hl = o[torch.arange(B), last]
        lg = torch.nn.functional.linear(hl, W.to(hl.dtype)).float()
    return torch.tanh(lg / cap) * cap if cap else lg


def evaluate(ph, pairs):
    model.eval()
    P = []
    with torch.no_grad():
        for k in range(0, len(ph), 32):
            P.append(torch.softmax(logits(ph[k : k + 32]), -1))
    model.train()
    P = torch.cat(P)
    y = torch.as_tensor(pairs.targets)
    return float((P.argmax(1) == y).float().mean()), float(-torch.log(P[torch.arange(len(y)), y]).mean())


print("val prior", np.bincount(va.targets, minlength=6) / len(va), flush=True)
print("step0 val", evaluate(pva, va), flush=True)
rng = np.random.default_rng(0)
t = time.time()
seen = 0
perm = []
for s in range(a.steps):
    if len(perm) < a.bs:
        perm = list(rng.permutation(len(tr))) + perm
    b = [perm.pop() for _ in range(a.bs)]
    lg = logits([ptr[i] for i in b])
    y = torch.as_tensor(tr.targets[b])
    loss = torch.nn.functional.cross_entropy(lg, y)
    loss.backward()
    opt.step()
    sched.step()
    opt.zero_grad()
    seen += a.bs
    if (s + 1) % a.eval_every == 0:
        el = time.time() - t
        acc, ce = evaluate(pva, va)
        print(
            f"step {s + 1} ex {seen} train_s {el:.0f} ex/s {seen / el:.1f} loss {loss.item():.3f} val_acc {acc:.3f} val_ce {ce:.3f}",
            flush=True,
        )
