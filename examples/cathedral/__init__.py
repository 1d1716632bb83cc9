"""The virtual cathedral of ``examples/cathedral_demo.py``: sky sampling, the Blender interior,
its Cycles animation, the contact sheet, the charts and the summary of measured figures.

Modules: ``pipeline`` (resumable stages on disk), ``sky`` (the HDRIs shipped with bpy, and the
light plane a window sees of them), ``windows`` (the nave's windows, plain data), ``scene`` (the
nave, rose and lancet windows, camera and World, built with bpy; windows shaded by the add-on's
Vitrail Window node or by Image Textures), ``render`` (Cycles frames with per-frame progress),
``contact`` (contact sheet), ``charts`` (the demo's charts and the model tiers' speed-accuracy
charts), ``summary`` (summary.md and summary.json). Only ``scene`` and ``render`` import bpy
(and ``sky.load_hdri``, which lets Blender read its own EXRs).
"""
