"""What CPU this is: its model name and the vector/matrix units PyTorch can use.

Figures from different machines must never be mixed silently (a 3-D conv runs ~4× slower on a
Xeon without AMX than on one with it, and bf16 is emulated without native units), so every
benchmark table and evaluation report names the CPU with `describe_cpu()`.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def native_bf16() -> bool:
    """Whether this CPU has bf16 matrix units (AMX tiles or AVX512-BF16). Elsewhere PyTorch
    emulates bf16: on an AVX2-only EPYC the slim model took 268 ms in bf16 against 13.6 ms fp32."""
    import torch

    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def cpu_capability() -> str:
    """PyTorch's widest kernel set here (DEFAULT, AVX2, AVX512), with AMX / AVX512-BF16 named."""
    import torch

    units = [torch.backends.cpu.get_cpu_capability()]
    if torch.cpu._is_amx_tile_supported():
        units.append("AMX")
    if torch.cpu._is_avx512_bf16_supported():
        units.append("AVX512-BF16")
    return "+".join(units)


def describe_cpu() -> str:
    """One line for a report: model, cores, capability and whether bf16 is native."""
    return (f"{cpu_model()} ({os.cpu_count()} cores; {cpu_capability()}; "
            f"native bf16: {'yes' if native_bf16() else 'no'})")
