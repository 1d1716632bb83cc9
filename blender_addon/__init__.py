"""VITRAIL for Blender: stained-glass windows relit from the scene's sky.

Adds the "Vitrail Window" shader node (Add ▸ Texture), handlers that relight it when the sky,
the window or the frame changes, and the operators ``vitrail.relight``, ``vitrail.recover`` and
``vitrail.learn_dictionary``. The ``vitrail`` Python module ships as a wheel beside this package
(``blender_manifest.toml``), so ``import vitrail`` works in Blender's console with the same API
as outside Blender. See README.md.
"""
from __future__ import annotations

import bpy

from . import cache, handlers, node, operators

_CLASSES = node.CLASSES + operators.CLASSES
_MENU = "NODE_MT_category_shader_texture"


def register() -> None:
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    menu = getattr(bpy.types, _MENU, None)
    if menu is not None:
        menu.append(node.menu_draw)
    handlers.register()


def unregister() -> None:
    handlers.unregister()
    menu = getattr(bpy.types, _MENU, None)
    if menu is not None:
        menu.remove(node.menu_draw)
    for cls in reversed(_CLASSES):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
    cache.clear()
    node._image_keys.clear()
