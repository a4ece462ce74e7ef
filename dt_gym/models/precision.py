"""Numeric precision of training and inference: ``"fp32"`` or ``"bf16"`` (autocast), and the pieces that keep bf16
fast and accurate on CPUs with AMX / AVX-512 BF16.

Measured on this project's Xeon (``benchmarks/bench_training.py``, ``../shared/notes/cpu-training.md``): bf16
autocast makes matmuls and convolutions 3-5x faster, but PyTorch's CPU flash-attention backward and GroupNorm
backward are slower in bf16 than in fp32. So under ``"bf16"`` attention runs on the math SDPA backend (plain
matmuls, which autocast speeds up; while training, :mod:`dt_gym.models.transformer` writes it out instead) and
:class:`FP32GroupNorm` normalizes in fp32; weights, optimizer state and
losses stay fp32 (autocast casts per op), so checkpoints are the same either way.

Only some CPUs compute bf16 natively (AMX-BF16, AVX-512 BF16). Elsewhere PyTorch emulates it: on an AMD EPYC
without AVX-512 BF16, ``bench_training.py --threads 1`` measured a policy training step at 694 ms in fp32 and
7848 ms in bf16 (11x slower). So every default here is ``"auto"`` (:func:`resolve_precision`), never a fixed
``"bf16"``.
"""

from __future__ import annotations

import contextlib
import copy
import functools

import torch
from torch import nn

__all__ = ["PRECISIONS", "PRECISION_CHOICES", "autocast", "FP32GroupNorm", "check_precision", "native_bf16",
           "resolve_precision", "bf16_inference_copy", "cpu_bf16_flags", "BF16_CPU_FLAGS", "describe_precision",
           "inference_copy"]

PRECISIONS = ("fp32", "bf16")  # what a computation runs in
PRECISION_CHOICES = ("auto", *PRECISIONS)  # what a user may ask for: "auto" resolves per device
# CPU flags under which bf16 matmuls run natively (Linux /proc/cpuinfo names). Without them PyTorch emulates bf16:
# on an AMD EPYC without AVX-512 BF16 a policy training step was 11x slower in bf16 than in fp32.
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
CPUINFO = "/proc/cpuinfo"


def check_precision(precision: str, what: str = "precision", allowed: tuple[str, ...] = PRECISIONS) -> str:
    if precision not in allowed:
        raise ValueError(f"{what} must be one of {allowed}, got {precision!r}")
    return precision


def native_bf16(device: torch.device | str = "cpu") -> bool:
    """Whether ``device`` computes bf16 matmuls natively: a CUDA GPU with bf16 support, or a CPU with AMX-BF16 or
    AVX-512 BF16 (Linux ``/proc/cpuinfo`` flags). Elsewhere bf16 is emulated and slower than fp32."""
    return _native_bf16(str(torch.device(device)))


@functools.cache  # asked at every replan; the hardware does not change
def _native_bf16(device_name: str) -> bool:
    device = torch.device(device_name)
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False))
    if device.type != "cpu":
        return False
    return bool(cpu_bf16_flags())


def cpu_bf16_flags() -> tuple[str, ...]:
    """The bf16 flags of :data:`BF16_CPU_FLAGS` this CPU reports (``()``: none, or no ``/proc/cpuinfo`` to read,
    in which case bf16 is assumed emulated: the safe side, fp32 is never the slow one)."""
    try:
        with open(CPUINFO) as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        return ()
    return tuple(f for f in BF16_CPU_FLAGS if f in flags)


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """``"fp32"`` / ``"bf16"`` unchanged; ``"auto"``: ``"bf16"`` where :func:`native_bf16`, else ``"fp32"``."""
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return check_precision(precision)


def describe_precision(requested: str, resolved: str, device: torch.device | str = "cpu") -> str:
    """One line saying what ``requested`` resolved to on ``device`` and why (for a run's log)."""
    device = torch.device(device)
    if requested != "auto":
        return f"precision {resolved} (as requested)"
    if device.type == "cpu":
        flags = cpu_bf16_flags()
        why = f"CPU has {', '.join(flags)}" if flags else f"CPU has none of {', '.join(BF16_CPU_FLAGS)}"
    else:
        why = f"{device} {'has' if resolved == 'bf16' else 'lacks'} native bf16"
    return f"precision auto -> {resolved} ({why})"


def bf16_inference_copy(module: nn.Module) -> nn.Module:
    """A frozen bf16 copy of ``module`` for inference (real bf16 matmuls, no per-op casts as under autocast).

    Its tanh-approximate GELUs become exact (erf) ones: PyTorch's CPU tanh GELU runs ~4x slower than erf here, and
    the two differ by < 5e-4, under bf16's own rounding (~4e-3 relative)."""
    twin = copy.deepcopy(module).to(torch.bfloat16).requires_grad_(False).eval()
    for m in twin.modules():
        if isinstance(m, nn.GELU):
            m.approximate = "none"
    return twin


def inference_copy(owner: nn.Module, name: str, precision: str) -> nn.Module:
    """``owner``'s submodule ``name`` for inference at ``precision``: itself for fp32; for bf16 a
    :func:`bf16_inference_copy` of it, made once and remade whenever its weights change (trained, loaded, moved),
    kept out of ``owner``'s module tree so it is never saved, trained or counted."""
    check_precision(precision, "sample: precision")
    module = getattr(owner, name)
    if precision == "fp32":
        return module
    key = tuple((p.data_ptr(), p._version) for p in module.parameters())
    slot = f"_bf16_{name}"
    cached = owner.__dict__.get(slot)
    if cached is None or cached[0] != key:
        object.__setattr__(owner, slot, (key, bf16_inference_copy(module)))  # bypasses submodule registration
    return owner.__dict__[slot][1]


@contextlib.contextmanager
def autocast(precision: str, device: torch.device | str = "cpu"):
    """The forward-pass context of ``precision`` on ``device`` (a no-op for ``"fp32"``)."""
    check_precision(precision)
    if precision == "fp32":
        yield
        return
    device = torch.device(device)
    with contextlib.ExitStack() as stack:
        stack.enter_context(torch.autocast(device.type, dtype=torch.bfloat16))
        if device.type == "cpu":  # CPU flash attention's bf16 backward is slower than the math path
            from torch.nn.attention import SDPBackend, sdpa_kernel

            stack.enter_context(sdpa_kernel([SDPBackend.MATH]))
        yield


class FP32GroupNorm(nn.GroupNorm):
    """``nn.GroupNorm`` that always normalizes in fp32 (same parameters and state-dict keys): under bf16 autocast
    the CPU GroupNorm kernels, forward and backward, are several times slower than in fp32."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype == torch.float32 and not torch.is_autocast_enabled(x.device.type):
            return super().forward(x)
        with torch.autocast(x.device.type, enabled=False):
            return super().forward(x.float())
