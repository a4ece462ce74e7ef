"""Is there a Vulkan render device SAPIEN can use? ManiSkill needs one even for state observations.

On a CPU-only machine this needs Mesa >= 25 lavapipe (Debian: ``mesa-vulkan-drivers`` from bookworm-backports);
older lavapipe lacks ``descriptorBindingPartiallyBound`` and SAPIEN rejects it (``shared/notes/mshab.md`` section 3).
Tests use :func:`render_device_unavailable` to skip with the reason.
"""

from __future__ import annotations

import functools
import importlib.util

__all__ = ["render_device_unavailable"]


@functools.lru_cache(maxsize=1)
def render_device_unavailable() -> str | None:
    """``None`` when ManiSkill envs can be made here, else the reason (missing package or no render device)."""
    for pkg, hint in (("mani_skill", "pip install 'dt-gym[maniskill]'"), ("sapien", "it comes with mani-skill")):
        if importlib.util.find_spec(pkg) is None:
            return f"python package {pkg} is not installed ({hint})"
    try:
        import sapien

        sapien.render.RenderSystem(sapien.Device("cpu"))
    except Exception as e:  # SAPIEN raises RuntimeError subclasses with the Vulkan error text
        return (f"no Vulkan render device for SAPIEN ({type(e).__name__}: {e}); install Mesa >= 25 lavapipe "
                f"(mesa-vulkan-drivers from bookworm-backports) and libvulkan1")
    return None
