"""Every kernel module of the project compiles for CUDA (sm_90, Hopper), here without a GPU.

Warp's wheel carries NVRTC, so CUDA code generation and compilation run on the CPU-only CI
machine: a kernel that only breaks in its CUDA build (a builtin missing on the device, a
type the CUDA codegen rejects) fails this test long before anyone gets a GPU. It proves the
kernels build for Hopper, not that they are right there; that is what the `gpu` tests do.
"""

from __future__ import annotations

import importlib
import pkgutil

import pytest
import warp as wp
from warp._src import context

import render
import sim


def _project_modules():
    for pkg in (sim, render):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            # __main__ modules run a CLI on import; GL and preview hold no Warp kernels
            if info.name.endswith("__main__") or info.name.startswith(("render.gl",
                                                                        "render.preview")):
                continue
            importlib.import_module(info.name)
    # the pair-force kernels are generated per law: make the shipped laws' modules exist
    from sim.pairs import laws
    from sim.pairs._kernels import pair_kernels

    for law in (laws.INVERSE_SQUARE_SOFT, laws.INVERSE_SQUARE_POINT, laws.LENNARD_JONES,
                laws.YUKAWA):
        for fast in (False, True):
            pair_kernels(law, fast_math=fast)
    return {name: m for name, m in context.user_modules.items()
            if name.startswith(("sim.", "render.", "kinema_"))}


def _has_kernels(module) -> bool:
    return any(not k.is_generic or k.overloads for k in module.kernels.values())


def test_every_kernel_module_compiles_for_sm90(tmp_path):
    mods = _project_modules()
    with_kernels = {n: m for n, m in mods.items() if _has_kernels(m)}
    assert len(with_kernels) >= 20, sorted(with_kernels)
    assert any(n.startswith("kinema_pairs_") for n in with_kernels)  # generated modules too
    failures = {}
    for name, module in sorted(with_kernels.items()):
        try:
            wp.compile_aot_module(module, arch=90, module_dir=str(tmp_path / name), use_ptx=True)
        except Exception as exc:  # collect all, report together
            failures[name] = f"{type(exc).__name__}: {exc}"[:400]
    assert not failures, "CUDA build failed:\n" + "\n".join(f"{k}: {v}" for k, v in failures.items())
    built = list(tmp_path.rglob("*.ptx"))
    assert len(built) >= len(with_kernels), [p.name for p in built][:5]


@pytest.mark.parametrize("name", ["sim.pairs.laws", "render.raster._shading"])
def test_function_only_modules_hold_no_kernels(name):
    # modules of @wp.func helpers only: nothing to build on their own (they compile inside
    # the kernels above); if one gains a kernel it must join the build list
    importlib.import_module(name)
    assert not _has_kernels(context.user_modules[name])
