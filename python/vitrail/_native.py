"""Loads the compiled core, ``vitrail._vitrail``, built for the best instruction set this CPU has.

A portable wheel (the Blender extension's) carries two builds of the same module: ``_vitrail``
for x86-64-v2 (any x86-64 CPU since about 2009) and ``_vitrail_v3`` for x86-64-v3 (AVX2, FMA,
F16C: the relighting and solver kernels run ~2-6x faster there). The whole module is dispatched,
not single kernels, because Eigen picks its vector width at compile time. A developer build has
only ``_vitrail``. ``VITRAIL_CPU=baseline`` forces the baseline build (for comparisons).
"""
from __future__ import annotations

import importlib
import os
import sys

#: CPU flags (as /proc/cpuinfo names them) that x86-64-v3 requires beyond x86-64-v2.
X86_64_V3 = frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})


def cpu_flags() -> frozenset:
    """The running CPU's feature flags (Linux); empty where they cannot be read."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def load(package: str = "vitrail"):
    """The compiled module, registered as ``<package>._vitrail`` whichever build it is."""
    name = f"{package}._vitrail"
    if name in sys.modules:
        return sys.modules[name]
    module = None
    if os.environ.get("VITRAIL_CPU", "").lower() != "baseline" and X86_64_V3 <= cpu_flags():
        try:
            module = importlib.import_module(f"{package}._vitrail_v3")
        except ImportError:  # no such build here (a developer build): the baseline one
            module = None
    if module is None:
        module = importlib.import_module(name)
    sys.modules[name] = module
    return module


def variant() -> str:
    """Which build was loaded: "x86-64-v3" or "baseline"."""
    module = sys.modules.get("vitrail._vitrail")
    return "x86-64-v3" if module is not None and module.__name__.endswith("_v3") else "baseline"
