"""Device and dtype policy for the scoring LLM.

CUDA when present (bf16 if the GPU supports it); on CPU bf16 weights where the CPU has native bf16
matmuls (AMX / AVX512-BF16), fp32 otherwise. Gemma 3 is never run in fp16 (its activations overflow).
"""

from __future__ import annotations

import functools
import os
import platform
from pathlib import Path

import torch

from cofine.errors import CofineError

DTYPES: dict[str, torch.dtype] = {"bf16": torch.bfloat16, "fp32": torch.float32, "fp16": torch.float16}
DTYPE_NAMES: dict[torch.dtype, str] = {v: k for k, v in DTYPES.items()}


@functools.cache
def cpu_supports_bf16() -> bool:
    """True when this CPU has native bf16 matmul instructions (AMX-BF16 or AVX512-BF16)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    flags: set[str] = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags.update(line.split(":", 1)[1].split())
            break
    if flags & {"amx_bf16", "avx512_bf16"}:
        return True
    return torch.backends.cpu.get_cpu_capability() in {"AVX512_BF16", "AMX"}


def cpu_has_avx512() -> bool:
    """True when torch's CPU kernels use AVX-512 (or AMX); with AVX2 only, fp32 ran ~2x slower here."""
    return torch.backends.cpu.get_cpu_capability().startswith(("AVX512", "AMX"))


def resolve_device(device: str | None) -> torch.device:
    """``None``/``"auto"`` → CUDA when available, else CPU; an explicit device is validated."""
    if device in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise CofineError(
            f"--device {device!r} is not a torch device; use auto, cpu, cuda or cuda:N"
        ) from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise CofineError(f"--device {device} was asked for but CUDA is not available; use --device cpu")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise CofineError(f"--device {device}: this machine has {torch.cuda.device_count()} CUDA device(s) "
                          f"(cuda:0..cuda:{torch.cuda.device_count() - 1}); pick one of those")
    mps = getattr(torch.backends, "mps", None)
    if dev.type == "mps" and not (mps is not None and mps.is_available()):
        raise CofineError(f"--device {device} was asked for but this torch has no MPS (Apple GPU) support; "
                          "use --device cpu")
    if dev.type not in ("cpu", "cuda", "mps"):  # meta holds no data; xla, hpu, ... are not supported
        raise CofineError(f"--device {device!r} cannot run a model here; use auto, cpu, cuda or cuda:N")
    return dev


def resolve_dtype(dtype: str | None, device: torch.device, model_type: str = "") -> torch.dtype:
    """Pick the weight dtype: ``auto`` → bf16 on bf16-capable hardware, else fp32.

    fp16 is refused for Gemma-family models (their residual stream overflows fp16).
    """
    if dtype in (None, "", "auto"):
        if device.type == "cuda":
            return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float32
        return torch.bfloat16 if device.type == "cpu" and cpu_supports_bf16() else torch.float32
    if dtype not in DTYPES:
        raise CofineError(f"--dtype {dtype!r} is not one of auto, bf16, fp32, fp16; pick one of those")
    if dtype == "fp16" and model_type.startswith("gemma"):
        raise CofineError(
            f"--dtype fp16 is not allowed for {model_type} models (Gemma overflows in fp16); use --dtype bf16 or fp32"
        )
    return DTYPES[dtype]


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def threads_per_process(threads: int | None, parallel: int) -> int | None:
    """``threads`` if set; with ``parallel`` processes at a time, the available cores / ``parallel``; else None."""
    if threads is not None or parallel <= 1:
        return threads
    return max(1, available_cores() // parallel)


def machine_description() -> str:
    """CPU/GPU of this machine in words, for the report header."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    n = available_cores()
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"
    return f"{cpu} ({n} cores available){gpu}, {platform.system()} {platform.release()}"


def set_threads(n: int | None) -> None:
    """torch.set_num_threads(n) unless n is None (also the initializer of parallel sweep workers)."""
    if n is not None:
        torch.set_num_threads(n)
