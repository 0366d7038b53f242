"""Loading the scoring LLM g (paper §2): embedded Gemma 3 270M, any HF model, the tiny test model, adapters.

The embedded model is read from its converted Hugging Face folder (:mod:`cofine.scoring.gguf`).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from cofine.errors import CofineError
from cofine.labels import ALPHABETS, alphabet_of, check_num_options
from cofine.scoring.adapter_file import ADAPTER_META, adapter_identity
from cofine.scoring.device import DTYPE_NAMES, resolve_device, resolve_dtype
from cofine.scoring.gguf import embedded_dir, embedded_identity
from cofine.scoring.tiny import build_tiny, is_tiny_model, parse_tiny

EMBEDDED = "embedded"
# the prompt contract (docs/contracts.md) ends every prompt with this text
PROBE_PROMPT = "Your next action (choose number):\nAction:"


@dataclass(frozen=True)
class AnswerTokens:
    """Where one alphabet's answer is read: the text after the prompt, and the token id of each label there."""

    prefix: str
    ids: torch.Tensor  # (L,)

    def to(self, device) -> AnswerTokens:
        return AnswerTokens(self.prefix, self.ids.to(device))


@dataclass
class LoadedModel:
    """A causal LM ready for option scoring, with what identifies it in results files."""

    model: torch.nn.Module
    tokenizer: object
    identity: str
    adapter_identity: str | None
    device: torch.device
    dtype: torch.dtype
    answers: dict[str, AnswerTokens]  # per alphabet ("digits", "letters"): where the answer is read and its ids
    answer_prefix: str = " "
    max_length: int = 32768  # the model's context length (max_position_embeddings)
    meta: dict = field(default_factory=dict)
    label_errors: dict[str, str] = field(default_factory=dict)  # alphabet -> why this tokenizer cannot use it

    @property
    def dtype_name(self) -> str:
        return DTYPE_NAMES.get(self.dtype, str(self.dtype))

    def _answer(self, k: int) -> AnswerTokens:
        alphabet = alphabet_of(k)
        if alphabet in self.label_errors:
            raise CofineError(f"a step has {k} options: {self.label_errors[alphabet]}")
        if alphabet not in self.answers:
            raise CofineError(
                f"a step has {k} options, labelled by {alphabet}, but this model was loaded with "
                f"max_options={max(len(a.ids) for a in self.answers.values())}; load it with max_options={k} or more"
            )
        return self.answers[alphabet]

    def ids_for(self, k: int) -> torch.Tensor:
        """(k,) token ids of the labels of a step with k options (``cofine.labels.labels_for(k)``)."""
        return self._answer(k).ids[:k]

    def prefix_for(self, k: int) -> str:
        """What follows the prompt before the answer label of a step with k options."""
        return self._answer(k).prefix

    @property
    def option_ids(self) -> torch.Tensor:
        """(6,) token ids of "0".."5": the six options of BabyAI and minicity."""
        return self.ids_for(6)


@functools.cache
def load_tokenizer(path: str):
    """A (cached per process) tokenizer from a local folder or hub id."""
    from transformers import AutoTokenizer

    return AutoTokenizer.from_pretrained(path)


def embedded_tokenizer():
    """The real Gemma 3 tokenizer of the embedded model (used by the tiny model too)."""
    return load_tokenizer(str(embedded_dir()))


# ---------------------------------------------------------------- identities


def _fingerprint_dir(path: Path) -> str:
    """A cheap content fingerprint of a model folder: config + each weight file's size, head and tail."""
    h = hashlib.sha256()
    for f in sorted(path.iterdir()):
        if f.name == "config.json":
            h.update(f.read_bytes())
        elif f.suffix in {".safetensors", ".bin", ".pt", ".pth", ".gguf"}:
            size = f.stat().st_size
            h.update(f"{f.name}:{size}".encode())
            with f.open("rb") as fh:
                h.update(fh.read(1 << 20))
                fh.seek(max(0, size - (1 << 20)))
                h.update(fh.read(1 << 20))
    return h.hexdigest()[:12]


def _looks_like_path(model: str) -> bool:
    return model.startswith(("/", ".", "~")) or model.count("/") > 1 or "\\" in model or model.endswith("/")


# ---------------------------------------------------------------- option tokens


def _label_ids(tokenizer, probe: str, answer_prefix: str, labels: tuple[str, ...]) -> AnswerTokens | str:
    """The answer position of ``labels`` and their ids there, or the first label that is not one token.

    The position is after ``prompt + answer_prefix`` where every label is one more token there (digits in
    Gemma: " " then "7"); else after ``prompt`` where ``answer_prefix + label`` is one token for every label
    (letters in Gemma: " A" is one token).
    """
    bad = (-1, labels[0])  # (labels that passed, the label that failed) of the position that got furthest
    for enc_prefix in dict.fromkeys((answer_prefix, "")):  # an empty answer prefix has one position only
        base = list(tokenizer(probe + enc_prefix)["input_ids"])
        ids: list[int] = []
        for d in labels:
            full = list(tokenizer(probe + answer_prefix + d)["input_ids"])
            if len(full) != len(base) + 1 or full[: len(base)] != base:
                bad = max(bad, (len(ids), d))
                break
            ids.append(full[-1])
        else:
            if len(set(ids)) == len(ids):
                return AnswerTokens(enc_prefix, torch.tensor(ids, dtype=torch.long))
            bad = max(bad, (len(ids) - 1, f"{labels[0]}..{labels[-1]} (two labels share one token)"))
    return bad[1]


def probe_option_tokens(
    tokenizer, answer_prefix: str = " ", probe: str = PROBE_PROMPT, max_options: int | None = None
) -> tuple[dict[str, AnswerTokens], dict[str, str]]:
    """(answer tokens per alphabet, why an alphabet is unavailable) for steps up to ``max_options`` options.

    ``max_options`` None: the digits are required, the letters (steps of more than ten options) are
    taken where the tokenizer has them, else their reason is returned. A required alphabet whose label
    is not one token raises a CofineError naming that label.
    """
    name = getattr(tokenizer, "name_or_path", None) or type(tokenizer).__name__
    need = ALPHABETS if max_options is None else dict.fromkeys(
        alphabet_of(k) for k in range(2, check_num_options(max_options, "max_options") + 1)
    )
    out: dict[str, AnswerTokens] = {}
    errors: dict[str, str] = {}
    for alphabet in need:
        got = _label_ids(tokenizer, probe, answer_prefix, ALPHABETS[alphabet])
        if not isinstance(got, str):
            out[alphabet] = got
            continue
        why = f"tokenizer {name} does not encode option label {got!r} as one token after the answer prefix {answer_prefix!r}"
        if alphabet == "digits":
            raise CofineError(f"{why}; use a model whose tokenizer has single-token digits (e.g. Gemma, Llama 3, Qwen)")
        if max_options is not None:
            raise CofineError(f"{why}; steps of more than 10 options need a model that does (or max_options=10)")
        errors[alphabet] = f"{why}; steps of more than 10 options need a model that does"
    return out, errors


def check_option_tokens(
    tokenizer, answer_prefix: str = " ", probe: str = PROBE_PROMPT, max_options: int = 26
) -> dict[str, AnswerTokens]:
    """Per alphabet the steps up to ``max_options`` options need, where its labels are read and their ids.

    g(a | ℓ) (paper eq. 1) is read off the next-token logits at the answer position, which is only
    sound when every label of a step is exactly one token there; a label that is not raises a CofineError
    naming it.
    """
    return probe_option_tokens(tokenizer, answer_prefix, probe, max_options)[0]


# ---------------------------------------------------------------- adapters


def _check_adapter(adapter: str, base_identity: str) -> Path:
    """Validate an adapter folder (peft files + cofine_adapter.json) against the base model's identity."""
    path = Path(adapter).expanduser()
    if not path.is_dir():
        raise CofineError(
            f"adapter {adapter} does not exist or is not a folder; pass the folder `cofine train` wrote"
        )
    if not (path / "adapter_config.json").is_file():
        raise CofineError(
            f"adapter {adapter} has no adapter_config.json; pass a folder saved by `cofine train`"
        )
    from cofine.scoring.adapter_file import check_adapter_config, check_adapter_weights, read_adapter_meta

    check_adapter_config(path)
    check_adapter_weights(path)  # before peft: a folder without weights makes peft try the hub
    meta = read_adapter_meta(path, ADAPTER_META)
    trained_for = meta.get("base_model")
    if trained_for and trained_for != base_identity:
        raise CofineError(
            f"adapter {adapter} was trained for base model {trained_for}, not {base_identity}; "
            f"pass --model {_model_arg(trained_for)}"
        )
    return path


def _apply_adapter(model: torch.nn.Module, path: Path, base_identity: str, merge: bool):
    """Apply a checked LoRA adapter to the fp32 base model; merge it into the weights unless ``merge=False``."""
    from peft import PeftModel

    from cofine.scoring.adapter_file import read_adapter_meta

    # missing or unexpected adapter keys (renamed tensors) would load as a fresh LoRA, scoring the base model
    # under the adapter's name: an error, never peft's warning
    strict = {"strict_adapter_check": "error"} if "strict_adapter_check" in inspect.signature(
        PeftModel.from_pretrained).parameters else {}
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("error", message=".*(missing|unexpected) adapter keys.*")
            peft_model = PeftModel.from_pretrained(model, str(path), is_trainable=not merge, **strict)
    except (RuntimeError, ValueError, KeyError, TypeError, UserWarning) as e:
        first = (str(e).splitlines()[0] if str(e) else type(e).__name__)[:300]
        raise CofineError(
            f"adapter {path} does not fit model {base_identity} ({first}); pass the matching --model"
        ) from None
    return (peft_model.merge_and_unload() if merge else peft_model), read_adapter_meta(path, ADAPTER_META)


def _model_arg(identity: str) -> str:
    """The --model value that reproduces an identity (best effort, for error messages)."""
    kind, _, rest = identity.partition(":")
    if kind == "embedded":
        return "embedded"
    if kind == "tiny":
        return identity
    return rest.rsplit("@", 1)[0]


# ---------------------------------------------------------------- load_model


@dataclass
class _Source:
    """Where a model comes from, known before any weights are read."""

    identity: str
    tokenizer: object
    model_type: str
    build: Callable[[], torch.nn.Module]  # -> fp32 model


def _hub_or_local(model: str) -> _Source:
    """A local HF folder or a Hugging Face id (config and tokenizer read, weights not yet)."""
    from transformers import AutoConfig, AutoModelForCausalLM

    local = Path(model).expanduser()
    if local.exists():
        if not (local / "config.json").is_file():
            raise CofineError(f"model path {model} has no config.json; pass a Hugging Face model folder")
        identity, src = f"local:{local.resolve().name}@{_fingerprint_dir(local)}", str(local)
    elif _looks_like_path(model):
        raise CofineError(
            f"model path {model} does not exist; pass an existing folder, a Hugging Face id or 'embedded'"
        )
    else:
        identity, src = f"hf:{model}", model
    try:
        config = AutoConfig.from_pretrained(src)
        tok = load_tokenizer(src)
    except (OSError, ValueError) as e:
        raise CofineError(
            f"cannot load model {model} ({str(e).splitlines()[0]}); pass a local folder or a Hugging Face id that is "
            "already in the local cache (the first download needs network)"
        ) from None
    commit = getattr(config, "_commit_hash", None)
    if identity.startswith("hf:") and commit:
        identity += f"@{commit[:12]}"
    return _Source(
        identity,
        tok,
        config.model_type,
        lambda: AutoModelForCausalLM.from_pretrained(src, dtype=torch.float32),
    )


def _source(name: str) -> _Source:
    from transformers import AutoModelForCausalLM

    if name == EMBEDDED:
        folder = str(embedded_dir())
        return _Source(
            embedded_identity(),
            load_tokenizer(folder),
            "gemma3_text",
            lambda: AutoModelForCausalLM.from_pretrained(folder, dtype=torch.float32),
        )
    if is_tiny_model(name):
        seed = parse_tiny(name)
        return _Source(f"tiny:{seed}", embedded_tokenizer(), "gemma3_text", lambda: build_tiny(seed))
    return _hub_or_local(name)


def check_model(model: str | None = None) -> str:
    """The identity of ``model`` after the checks ``load_model`` makes before any weights are read (a
    missing local path, a Hugging Face id not in the cache, options that are not single tokens);
    raises a one-line CofineError. Cheap: config and tokenizer only."""
    return _checked_source(model)[0].identity


def _checked_source(
    model: str | None, answer_prefix: str = " ", max_options: int | None = None
) -> tuple[_Source, tuple[dict[str, AnswerTokens], dict[str, str]]]:
    """``model``'s source (config and tokenizer read, weights not), its answer tokens and label errors."""
    src = _source(EMBEDDED if model in (None, "", EMBEDDED) else model)
    return src, probe_option_tokens(src.tokenizer, answer_prefix, max_options=max_options)


def _fingerprint_module(net: torch.nn.Module) -> str:
    """A cheap fingerprint of a model object's weights: each parameter's name, shape and first values."""
    h = hashlib.sha256()
    with torch.no_grad():
        for name, p in net.named_parameters():
            head = p.detach().reshape(-1)[:64].float().cpu().numpy().tobytes()
            h.update(f"{name}:{tuple(p.shape)}".encode() + head)
    return h.hexdigest()[:12]


def wrap_model(
    model: torch.nn.Module,
    tokenizer,
    *,
    answer_prefix: str = " ",
    max_options: int | None = None,
    identity: str | None = None,
) -> LoadedModel:
    """A model object one has in hand (a ``PreTrainedModel`` or a ``PeftModel``) ready for scoring, as it is.

    Its device and dtype stay as they are. ``identity`` names it in results files and cache keys; by
    default ``object:<name_or_path>@<weights fingerprint>`` (a LoRA adapter's weights included).
    """
    if not isinstance(model, torch.nn.Module) or not hasattr(model, "get_output_embeddings"):
        raise CofineError(
            f"model must be a causal language model object (PreTrainedModel or PeftModel), got {type(model).__name__}"
        )
    if tokenizer is None:
        raise CofineError("a model object needs its tokenizer: pass tokenizer=AutoTokenizer.from_pretrained(...)")
    answers, label_errors = probe_option_tokens(tokenizer, answer_prefix, max_options=max_options)
    param = next(model.parameters())
    name = getattr(getattr(model, "config", None), "_name_or_path", None) or type(model).__name__
    ident = identity or f"object:{name}@{_fingerprint_module(model)}"
    max_len = int(getattr(getattr(model, "config", None), "max_position_embeddings", 0) or 32768)
    answers = {k: a.to(param.device) for k, a in answers.items()}
    return LoadedModel(model, tokenizer, ident, None, param.device, param.dtype, answers, answer_prefix, max_len, {},
                       label_errors)


def load_model(
    model: str | torch.nn.Module | None = None,
    adapter: str | None = None,
    device: str | None = None,
    dtype: str | None = None,
    *,
    merge_adapter: bool = True,
    answer_prefix: str = " ",
    tokenizer=None,
    max_options: int | None = None,
) -> LoadedModel:
    """Load g for option scoring: ``None``/"embedded", "tiny[:SEED]", a local folder, a HF id, or a model object.

    Weights are loaded in fp32, the adapter (if any) is applied and merged, and the result is cast to
    the resolved dtype (bf16 on bf16-capable CPUs/GPUs). Pass ``dtype="fp32"`` for fp32 master weights
    (training); ``merge_adapter=False`` keeps a trainable ``PeftModel`` (adapter weights stay fp32).
    A model object (``PreTrainedModel`` or ``PeftModel``) is used as it is, with ``tokenizer``
    (:func:`wrap_model`). The labels of steps up to ``max_options`` options (``cofine.labels``) must each
    be one token; by default the digits must, and the letters (more than ten options) are checked here
    and refused, naming the label, when a step needs them. Bad input (missing path, fp16 Gemma, a label that is not
    one token, foreign adapter) fails before weights load.
    """
    if isinstance(model, torch.nn.Module):
        if adapter is not None:
            raise CofineError("adapter= applies to a model loaded by name; apply it to the object yourself (peft)")
        return wrap_model(model, tokenizer, answer_prefix=answer_prefix, max_options=max_options)
    dev = resolve_device(device)
    src, (answers, label_errors) = _checked_source(model, answer_prefix, max_options)
    torch_dtype = resolve_dtype(dtype, dev, src.model_type)
    adapter_path = _check_adapter(adapter, src.identity) if adapter else None
    net = src.build()
    meta: dict = {}
    adapter_id = None
    if adapter_path is not None:
        net, meta = _apply_adapter(net, adapter_path, src.identity, merge_adapter)
        adapter_id = adapter_identity(adapter_path)
    if adapter_path is not None and not merge_adapter:
        net = _cast_base(net, dev, torch_dtype)
    else:
        net = net.to(device=dev, dtype=torch_dtype)
    net.eval()
    max_len = int(getattr(net.config, "max_position_embeddings", 0) or 32768)
    return LoadedModel(
        net,
        src.tokenizer,
        src.identity,
        adapter_id,
        dev,
        torch_dtype,
        {k: a.to(dev) for k, a in answers.items()},
        answer_prefix,
        max_len,
        meta,
        label_errors,
    )


def _cast_base(peft_model, dev: torch.device, dtype: torch.dtype):
    """Cast a PeftModel's frozen base weights to ``dtype`` but keep trainable adapter weights fp32."""
    for p in peft_model.parameters():
        p.data = p.data.to(dev, dtype=torch.float32 if p.requires_grad else dtype)
    return peft_model


def resolve_model(model: str | None, fallback: str | None) -> tuple[str | None, str | None]:
    """Pick the model to load: ``model`` if it is local (path or HF cache), else ``fallback`` if set.

    Returns (model_to_load, note) where note explains a fallback. ``None``/"embedded"/"tiny" are always local.
    """
    if model is None or model == "embedded" or is_tiny_model(model):
        return model, None
    if Path(model).expanduser().exists():
        return str(Path(model).expanduser()), None
    if fallback is None:
        return model, None
    if "/" in model and not model.startswith((".", "/", "~")) and _in_hf_cache(model):
        return model, None
    return fallback, (
        f"model '{model}' is not a local path nor in the Hugging Face cache; using fallback_model "
        f"'{fallback}' (download it first, e.g. `huggingface-cli download {model}`, or pass model=PATH)"
    )


def _in_hf_cache(repo_id: str) -> bool:
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:  # pragma: no cover - transformers depends on huggingface_hub
        return False
    try:
        hit = try_to_load_from_cache(repo_id, "config.json")
    except Exception:  # malformed id etc.: not cached
        return False
    return isinstance(hit, str)
