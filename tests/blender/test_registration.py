"""Registration: the node is in Add ▸ Texture and can be added through the API; unregistering
leaves no class, menu entry, handler or operator behind; both repeat cleanly."""
from __future__ import annotations

import bpy

import scenes  # noqa: F401  (puts the repository on sys.path)
import blender_addon
from blender_addon import handlers, node as node_mod

MENU = bpy.types.NODE_MT_category_shader_texture
OPERATORS = ("relight", "recover", "learn_dictionary")


def _ours_in_handlers():
    names = {fn.__name__ for _, fn in handlers._HANDLERS}
    found = []
    for attr in ("frame_change_pre", "frame_change_post", "render_pre", "load_post", "depsgraph_update_post"):
        found += [(attr, h.__name__) for h in getattr(bpy.app.handlers, attr)
                  if getattr(h, "__name__", "") in names and h.__module__.startswith("blender_addon")]
    return found


def _menu_draw_funcs():
    return [f for f in MENU._dyn_ui_initialize() if getattr(f, "__module__", "").startswith("blender_addon")]


def _operator_registered(name):
    try:
        getattr(bpy.ops.vitrail, name).get_rna_type()
        return True
    except (KeyError, AttributeError):
        return False


def _state():
    return {
        "node": bpy.types.Node.bl_rna_get_subclass_py(node_mod.NODE_IDNAME) is not None,
        "menu": len(_menu_draw_funcs()),
        "handlers": len(_ours_in_handlers()),
        "operators": [n for n in OPERATORS if _operator_registered(n)],
    }


class _Layout:
    """Records what a menu draw function asks for."""

    def __init__(self):
        self.ops = []

    def operator(self, idname, text="", icon="NONE"):
        class _Props:
            pass

        props = _Props()
        self.ops.append((idname, text, props))
        return props


class _PanelLayout:
    """Records the labels and properties a node's draw_buttons shows."""

    def __init__(self, log=None):
        self.log = [] if log is None else log

    def box(self, **kw):
        return _PanelLayout(self.log)

    row = column = box

    def label(self, text="", icon="NONE"):
        self.log.append(("label", text, icon))

    def prop(self, data, name, **kw):
        assert hasattr(data, name), name
        self.log.append(("prop", name))

    def template_ID(self, data, name, **kw):
        self.log.append(("prop", name))

    def operator(self, idname, **kw):
        self.log.append(("operator", idname))


def test_register_unregister_is_clean_and_repeatable():
    before = _state()
    assert before == {"node": False, "menu": 0, "handlers": 0, "operators": []}
    for _ in range(2):
        blender_addon.register()
        assert _state() == {"node": True, "menu": 1, "handlers": 4, "operators": list(OPERATORS)}
        blender_addon.unregister()
        assert _state() == before


def test_node_in_add_texture_menu_and_added_through_api(tmp_path):
    blender_addon.register()
    try:
        (draw,) = _menu_draw_funcs()
        fake = type("Menu", (), {})()
        fake.layout = _Layout()
        draw(fake, bpy.context)
        ((idname, text, props),) = fake.layout.ops
        assert idname == "node.add_node" and text == "Vitrail Window" and props.type == node_mod.NODE_IDNAME

        bpy.ops.wm.read_factory_settings(use_empty=True)
        mat = bpy.data.materials.new("Glass")
        n = mat.node_tree.nodes.new(node_mod.NODE_IDNAME)
        assert n.bl_label == "Vitrail Window"
        assert [s.name for s in n.outputs] == ["Color", "Alpha"]
        assert n.node_tree is not None and node_mod.image_of(n) is not None
        assert node_mod.image_of(n).is_float and node_mod.image_of(n).alpha_mode == "CHANNEL_PACKED"
        assert n.status_level == "INFO"  # no file yet, nothing raised
        n.filepath = str(tmp_path / "missing.exr")
        n.sky_source = "IMAGE"
        layout = _PanelLayout()
        node_mod.VitrailWindowNode.__dict__["draw_buttons"](n, bpy.context, layout)  # the Python function itself
        labels = [entry for entry in layout.log if entry[0] == "label"]
        assert labels[0][2] == "CANCEL" and "not found" in labels[0][1]   # the error, on the node
        assert ("prop", "sky_image") in layout.log and ("operator", "vitrail.relight") in layout.log
        # A copy gets its own inner tree and image; removing nodes frees what they own.
        m = mat.node_tree.nodes.new(node_mod.NODE_IDNAME)
        assert m.uid != n.uid and node_mod.image_of(m) != node_mod.image_of(n)
        images = {node_mod.image_of(n).name, node_mod.image_of(m).name}
        mat.node_tree.nodes.remove(n)
        mat.node_tree.nodes.remove(m)
        assert not images & set(bpy.data.images.keys())
        assert not [g for g in bpy.data.node_groups if g.name.startswith(node_mod.TREE_PREFIX)]
    finally:
        blender_addon.unregister()
    assert _state()["node"] is False
