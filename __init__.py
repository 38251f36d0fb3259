"""doasido: transfer human motion and appearance between monocular videos, inside Blender.

Registration only. The full tier needs numpy and scipy (and, for later stages, opencv, onnxruntime and
trimesh, bundled as wheels in the extension zip). If they cannot be imported, a base tier registers the
preferences and a sidebar panel that says what is missing, instead of failing to enable.
"""

import logging

log = logging.getLogger(__name__)

_registered: list = []
_missing: str = ""


def _full_modules() -> list:
    from . import operators
    from .doasido_addon import panels, prefs, props

    return [prefs, props, operators, panels]


def register() -> None:
    """Register every class, module by module, in dependency order."""
    global _missing
    try:
        modules = _full_modules()
        _missing = ""
    except ImportError as err:  # a bundled wheel failed to load: degrade, never crash on enable
        from .doasido_addon import base_tier

        _missing = f"{err.name or err}: {err}"
        log.error("doasido: running the base tier only, %s", _missing)
        base_tier.MISSING = _missing
        modules = [base_tier]
    for m in modules:
        m.register()
        _registered.append(m)


def unregister() -> None:
    """Unregister in reverse order of registration."""
    while _registered:
        _registered.pop().unregister()
