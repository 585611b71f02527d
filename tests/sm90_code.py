"""The sm_90 code of a Warp module generated on the CPU, without NVRTC (Warp internals; tests that need them are
skipped where this Warp build lacks them)."""

import pytest
import warp as wp
import warp._src.build as build

wp.init()
try:
    AVAILABLE = 90 in getattr(wp._src.context.runtime, "nvrtc_supported_archs", set()) and bool(
        wp._src.context.runtime.core.wp_is_mathdx_enabled())
except AttributeError:
    AVAILABLE = False

#: Marks a test that generates sm_90 code (Warp's sm_90 NVRTC and MathDx needed).
needs_sm90_code = pytest.mark.skipif(not AVAILABLE, reason="needs Warp's sm_90 NVRTC and MathDx")


class _Stop(Exception):
    pass


def generate_sm90(module, block_dim: int, tmp_path, monkeypatch) -> None:
    """Generate ``module``'s sm_90 code at ``block_dim`` threads a block (kernels' shared-memory totals and the
    cuBLASDx GEMMs it builds are then known) and stop before NVRTC compiles it."""

    def stop(*a, **k):
        raise _Stop()

    monkeypatch.setattr(build, "build_cuda", stop)
    module.get_module_identifier(block_dim=block_dim)
    name = module._get_compile_output_name(None, output_arch=90, use_ptx=True, block_dim=block_dim)
    with pytest.raises(_Stop):
        module._compile(None, str(tmp_path), name, output_arch=90, use_ptx=True,
                        options=module.resolved_options[block_dim])
