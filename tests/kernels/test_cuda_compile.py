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
    script.precompile(names, arch=90, ptx_arch=None, cache_dir=tmp_path)
    for name in names:
        folder = tmp_path / wp.get_module(name).get_module_identifier()
        binaries = list(folder.glob("*.sm90.cubin"))
        assert binaries and all(f.stat().st_size > 0 for f in binaries), f"{name}: no sm_90 CUBIN in {folder}"
        assert (folder / f"{folder.name}.meta").exists(), f"{name}: no module metadata written"
