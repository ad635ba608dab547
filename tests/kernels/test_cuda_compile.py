"""Every Warp kernel module of the project generates and compiles CUDA code, without a GPU.

CI has no GPU, so a kernel that only breaks in CUDA code generation (a construct the CPU backend
accepts, a type NVRTC rejects) would otherwise surface only on the device machine, in its scarce
minutes. Warp's bundled NVRTC compiles for an architecture without a device
(`scripts/precompile_cuda.py`, here CUBIN for sm_90 only: about 80 s on a 2-core CPU).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import warp as wp

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "precompile_cuda.py"
EXPECTED = {
    "kernels.sdf",
    "kernels.rod_kernels",
    "kernels.centerline",
    "kernels.parallel_newton",
    "kernels.parallel_frames",
}


def _script():
    spec = importlib.util.spec_from_file_location("precompile_cuda", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_kernel_module_compiles_for_cuda(tmp_path):
    script = _script()
    names = script.kernel_modules()
    assert EXPECTED <= set(names), f"kernel modules found: {names}"
    for name in names:
        module = wp.get_module(name)
        files = wp.compile_aot_module(module, arch=90, module_dir=tmp_path / name, use_ptx=False)
        binaries = [f for f in files if f.suffix == ".cubin"]
        assert binaries and all(f.stat().st_size > 0 for f in binaries), f"{name}: no sm_90 CUBIN in {files}"
        meta = tmp_path / name / f"{module.get_module_identifier()}.meta"
        assert meta.exists(), f"{name}: no module metadata written"
