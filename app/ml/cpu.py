"""Which x86-64 instruction-set path ONNX Runtime's int8 kernels take on this CPU, for figures and tests.

Accuracy and speed of a quantised model can differ between CPU kinds (AVX2 multiplies u8 x s8 with
VPMADDUBSW; AVX-512 VNNI and AVX-VNNI with VPDPBUSD; AMX with tile instructions), so every measured
figure records :func:`cpu_info` beside it.
"""

from __future__ import annotations

import os
import platform
from functools import cache
from pathlib import Path


def _cpuinfo_fields() -> tuple[str, set[str]]:
    """(model name, flag set) from /proc/cpuinfo; empty where it does not exist (not Linux)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine(), set()
    name, flags = "", set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not name:
            name = value.strip()
        elif key == "flags" and not flags:
            flags = set(value.split())
    return name or platform.machine(), flags


def int8_path(flags: set[str]) -> str:
    """The int8 matrix path a CPU with ``flags`` offers, best first: amx, avx512-vnni, avx-vnni, avx2, other."""
    if "amx_int8" in flags:
        return "amx"
    if "avx512_vnni" in flags:
        return "avx512-vnni"
    if "avx_vnni" in flags:
        return "avx-vnni"
    if "avx2" in flags:
        return "avx2"
    return "other"


@cache
def cpu_info() -> dict:
    """``{"model", "int8_path", "bf16_native", "cores"}`` of this machine."""
    name, flags = _cpuinfo_fields()
    return {"model": name, "int8_path": int8_path(flags),
            "bf16_native": bool({"avx512_bf16", "amx_bf16"} & flags), "cores": os.cpu_count()}
