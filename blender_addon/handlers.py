"""Application handlers: keep every Vitrail Window's image in step with its sky.

* ``frame_change_post`` — a new frame (playback, scrubbing, each frame of an animation render):
  the depsgraph has been evaluated at the new frame, so an animated sky (a keyframed Mapping
  rotation, a moving sun) and an animated window are read at their new values. (``frame_change_pre``
  runs before that evaluation and would see the previous frame's values.)
* ``render_pre`` — just before a render: catches edits made since the last update.
* ``load_post`` — a file was opened: caches are dropped (they describe another file) and every
  node is relit (the relit images are generated datablocks, not saved pixels).
* ``depsgraph_update_post`` — an edit to the World, a window object, the camera (object or lens)
  or the scene (active camera, render resolution) in the viewport; the camera and the resolution
  set an automatic level of detail.

All are ``@persistent`` (they survive loading files) and re-entrancy safe: a panorama render
of a procedural world changes frames in its temporary scene, which calls these handlers again.
Only what changed is recomputed (``cache``): an unchanged sky costs a hash per node.
"""
from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import cache, node as node_mod, sky

_busy = False


def _skip(scene) -> bool:
    return _busy or scene is None or scene.name.startswith(sky.PANO_SCENE)


def relight_node(node, scene=None, depsgraph=None) -> bool:
    """Relights one node now (property edits call this). True if its image changed."""
    global _busy
    if _busy:
        return False
    scene = scene or bpy.context.scene
    if scene is None:
        return False
    _busy = True
    try:
        return node_mod.refresh(node, scene, depsgraph)
    finally:
        _busy = False


def relight_all(scene=None, depsgraph=None) -> int:
    """Relights every Vitrail Window node of the file for ``scene``; returns how many images changed."""
    global _busy
    if _skip(scene):
        return 0
    _busy = True
    changed = 0
    try:
        for _mat, node in list(node_mod.iter_nodes()):
            changed += bool(node_mod.refresh(node, scene, depsgraph))
    finally:
        _busy = False
    return changed


@persistent
def on_frame_change_post(scene, depsgraph=None):
    relight_all(scene, depsgraph)


@persistent
def on_render_pre(scene, *_args):
    relight_all(scene, None)


@persistent
def on_load_post(*_args):
    cache.clear()
    node_mod._image_keys.clear()
    relight_all(bpy.context.scene, None)


@persistent
def on_depsgraph_update_post(scene, depsgraph=None):
    if _skip(scene) or depsgraph is None or not any(True for _ in node_mod.iter_nodes()):
        return
    relevant = False
    for update in depsgraph.updates:
        ident = update.id
        if isinstance(ident, bpy.types.World):
            relevant = True
        elif isinstance(ident, bpy.types.Object) and update.is_updated_transform:
            relevant = True  # a window (its sky) or the camera (the level of detail) moved
        elif isinstance(ident, (bpy.types.Camera, bpy.types.Scene)):
            relevant = True  # lens, active camera or render resolution: the footprint may have changed
        elif isinstance(ident, bpy.types.NodeTree) and not ident.name.startswith(node_mod.TREE_PREFIX):
            relevant = True
        if relevant:
            break
    if relevant:
        relight_all(scene, depsgraph)


_HANDLERS = (
    ("frame_change_post", on_frame_change_post),
    ("render_pre", on_render_pre),
    ("load_post", on_load_post),
    ("depsgraph_update_post", on_depsgraph_update_post),
)


def register() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        # A reloaded add-on has new function objects: drop the old ones by name.
        for old in [h for h in lst if getattr(h, "__name__", "") == fn.__name__
                    and getattr(h, "__module__", "") == fn.__module__]:
            lst.remove(old)
        lst.append(fn)


def unregister() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        for old in [h for h in lst if getattr(h, "__name__", "") == fn.__name__
                    and getattr(h, "__module__", "") == fn.__module__]:
            lst.remove(old)
