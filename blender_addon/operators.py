"""Operators: ``vitrail.relight``, ``vitrail.recover`` and ``vitrail.learn_dictionary``.

Recovery and dictionary learning take minutes on real windows, so from the UI they run in a
worker thread (:class:`Job`) while a modal operator shows progress in the status bar
(``window_manager.progress_*`` and the workspace status text) and Esc cancels: the job's progress
callback then returns False, the library raises ``vitrail.Cancelled`` and nothing is written.
In background mode (``bpy.app.background``: ``blender -b``, bpy as a module, the tests) the same
work runs synchronously — a call returns when the file is written. The work itself is plain
functions (:func:`recover`, :func:`learn`) for the console and scripts.
"""
from __future__ import annotations

import json
import os
import threading
import warnings
from typing import Callable, List, Optional

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from . import handlers, node as node_mod

Progress = Callable[[float], bool]


# ------------------------------------------------------------------------------------------------
# The work itself (plain functions: usable from the console and from tests)

def _scaled(progress: Optional[Progress], start: float, end: float) -> Optional[Progress]:
    """A progress callback reporting [0, 1] as [start, end] of ``progress``."""
    if progress is None:
        return None
    return lambda f: progress(start + (end - start) * float(f))


def _load_capture(manifest: str):
    """(observations, illuminations, geometry, description) of a capture manifest.

    The library's capture manifests (``vitrail.load_manifest``: TOML or JSON listing image files
    and exposure brackets) give stacks read region by region (``FileStackSource``); the JSON
    manifest ``vitrail simulate`` writes gives in-memory ``(P, H, W, C)`` arrays from its .npy files.
    """
    import vitrail

    if not os.path.isfile(manifest):
        raise FileNotFoundError(f"{manifest}: manifest not found")
    simulated = None
    if manifest.lower().endswith(".json"):
        try:
            with open(manifest, encoding="utf-8") as f:
                data = json.load(f)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{manifest}: not a valid JSON manifest: {exc}") from None
        if isinstance(data, dict) and data.get("format") == "vitrail-simulation":
            simulated = data
    if simulated is None:
        if not hasattr(vitrail, "load_manifest"):
            raise ValueError(f"{manifest}: not a 'vitrail simulate' manifest, and this vitrail build has no "
                             f"vitrail.load_manifest for capture manifests")
        m = vitrail.load_manifest(manifest)
        return m.observations, m.illuminations, m.geometry, f"{m.frames} pair(s) from {manifest}"
    base = os.path.dirname(os.path.abspath(manifest))
    arrays = []
    for key in ("observations", "illuminations"):
        rel = simulated.get(key)
        if not isinstance(rel, str):
            raise ValueError(f"{manifest}: missing {key!r} (a path to a .npy file)")
        path = os.path.join(base, rel)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{manifest}: {key} file {path} not found")
        a = np.load(path, allow_pickle=False)
        if a.ndim != 4:
            raise ValueError(f"{path}: expected a (P, H, W, C) stack, got shape {a.shape}")
        arrays.append(np.ascontiguousarray(a, dtype=np.float32))
    Y, L = arrays
    camera = tuple(simulated.get("camera_size") or (Y.shape[2], Y.shape[1]))
    light = tuple(simulated.get("light_size") or (L.shape[2], L.shape[1]))
    window = int(simulated.get("window") or 9)
    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=window)
    return Y, L, g, f"{Y.shape[0]} simulated pair(s) from {manifest}"


def recover(manifest: str, output: str, dictionary: str = "", shift: int = 1,
            progress: Optional[Progress] = None) -> str:
    """Recovers an LTM from a capture manifest and writes it to ``output`` (.exr); returns a summary.

    Without a dictionary: eq. (7); with one: eqs. (10)-(11), mu="auto". The library's tiled,
    out-of-core recovery (``vitrail.recover_tiled``) does the work where it exists: the file
    appears atomically when every tile is done, and a cancelled run keeps its finished tiles in
    ``output + ".partial"``, which the next run with the same inputs resumes from. Otherwise the
    stacks are read whole and solved by ``recover_banded`` / ``recover_sparse`` (atomic save).
    """
    import vitrail

    if not output.lower().endswith(".exr"):
        raise ValueError(f"{output}: the LTM file must end in .exr")
    parent = os.path.dirname(os.path.abspath(output))
    if not os.path.isdir(parent):
        raise FileNotFoundError(f"{output}: output folder {parent} does not exist")
    obs, ill, g, what = _load_capture(manifest)
    D = None
    if dictionary:
        if not os.path.isfile(dictionary):
            raise FileNotFoundError(f"{dictionary}: dictionary not found")
        D = vitrail.load_dictionary_exr(dictionary)
        if int(D.window) != int(g.window):
            g = g.with_window(int(D.window))  # keeps the manifest's camera-to-light map
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vitrail.VitrailWarning)
        if hasattr(vitrail, "recover_tiled"):
            options = dict(method="sparse", dictionary=D, shift=shift) if D is not None else dict(method="banded")
            vitrail.recover_tiled(obs, ill, g, output, progress=progress, **options)
            how = "tiled"
        else:
            if not isinstance(obs, np.ndarray):
                obs = obs.read_all(progress=_scaled(progress, 0.0, 0.15))
                ill = ill.read_all(progress=_scaled(progress, 0.15, 0.3))
                progress = _scaled(progress, 0.3, 1.0)
            if D is not None:
                ltm = vitrail.recover_sparse(obs, ill, g, D, mu="auto", shift=shift, progress=progress)
            else:
                ltm = vitrail.recover_banded(obs, ill, g, progress=progress)
            ltm.save(output)
            how = "in memory"
    kind = "sparse, eqs. (10)-(11)" if D is not None else "banded, eq. (7)"
    return f"wrote {output}: {kind}, camera {g.camera_size[0]}x{g.camera_size[1]}, {what} ({how})"


def learn(ltm_paths: List[str], output: str, atoms: int = 256, shift: int = 1, epochs: int = 10,
          material: str = "", progress: Optional[Progress] = None) -> str:
    """Learns a material dictionary (Algorithm 1) from LTM files and writes it to ``output`` (.exr)."""
    import vitrail

    if not ltm_paths:
        raise ValueError("no LTM files to learn from")
    ltms = []
    for p in ltm_paths:
        if not os.path.isfile(p):
            raise FileNotFoundError(f"{p}: LTM file not found")
        obj = vitrail.load(p)
        if not isinstance(obj, vitrail.Ltm):
            raise TypeError(f"{p}: a {type(obj).__name__} file; expected an LTM")
        ltms.append(obj)
    D = vitrail.learn_dictionary(ltms, atoms=atoms, shift=shift, epochs=epochs, material=material,
                                 progress=progress)
    vitrail.save_dictionary_exr(D, output)
    return f"wrote {output}: {D.size} atoms of {D.window}x{D.window}"


# ------------------------------------------------------------------------------------------------
# A worker thread with progress and cancel

class Job:
    """Runs ``work(progress)`` in a daemon thread. ``progress`` records the fraction and returns
    False once :meth:`cancel` was called, which makes the library raise ``vitrail.Cancelled``."""

    def __init__(self, label: str, work: Callable[[Progress], str]):
        self.label = label
        self._work = work
        self.fraction = 0.0
        self.result: Optional[str] = None
        self.error: Optional[BaseException] = None
        self.cancelled = False
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"vitrail-{label}", daemon=True)

    def start(self) -> "Job":
        self._thread.start()
        return self

    def _progress(self, fraction: float) -> bool:
        self.fraction = min(1.0, max(self.fraction, float(fraction)))
        return not self._cancel.is_set()

    def _run(self) -> None:
        import vitrail

        try:
            self.result = self._work(self._progress)
        except vitrail.Cancelled:
            self.cancelled = True
        except BaseException as exc:  # reported by the operator on the main thread
            self.error = exc

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def wait(self, timeout: Optional[float] = None) -> bool:
        self._thread.join(timeout)
        return self.done


class _JobOperator:
    """Mix-in: in the UI a worker thread under a modal operator (a dialog first asks for missing
    paths); in background mode (scripts, tests) synchronous."""

    _job: Optional[Job] = None
    _timer = None

    def make_work(self, context) -> Callable[[Progress], str]:
        raise NotImplementedError

    def on_success(self, context, message: str) -> None:
        pass

    def missing(self) -> bool:
        """True while a property the work needs is empty (invoke then asks for it)."""
        return False

    def execute(self, context):
        try:
            work = self.make_work(context)
        except Exception as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if not bpy.app.background and context.window is not None:
            return self._start_modal(context, work)
        try:  # scripts in background mode: synchronous, returns when the file is written
            message = work(lambda f: True)
        except Exception as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.on_success(context, message)
        self.report({"INFO"}, message)
        return {"FINISHED"}

    def invoke(self, context, event):
        if self.missing():
            return context.window_manager.invoke_props_dialog(self, width=480)
        return self.execute(context)

    def _start_modal(self, context, work):
        wm = context.window_manager
        self._job = Job(self.bl_label, work).start()
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _status(self, context, text: Optional[str]) -> None:
        ws = getattr(context, "workspace", None)
        if ws is not None:
            ws.status_text_set(text)

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()  # the worker sees it at its next progress report
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        wm = context.window_manager
        wm.progress_update(int(1000 * job.fraction))
        state = "cancelling..." if job._cancel.is_set() else "Esc to cancel"
        self._status(context, f"VITRAIL {self.bl_label}: {100 * job.fraction:.0f} % ({state})")
        if not job.done:
            return {"RUNNING_MODAL"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        self._status(context, None)
        if job.cancelled:
            self.report({"WARNING"}, f"{self.bl_label} cancelled: nothing written")
            return {"CANCELLED"}
        if job.error is not None:
            self.report({"ERROR"}, f"{self.bl_label} failed: {job.error}")
            return {"CANCELLED"}
        self.on_success(context, job.result)
        self.report({"INFO"}, job.result)
        return {"FINISHED"}


def _active_window_node(context):
    space = getattr(context, "space_data", None)
    tree = getattr(space, "edit_tree", None) if space is not None else None
    node = tree.nodes.active if tree is not None else None
    return node if node is not None and node.bl_idname == node_mod.NODE_IDNAME else None


class VITRAIL_OT_relight(bpy.types.Operator):
    """Relight Vitrail Window nodes from the sky now (all of them, or one material's)"""

    bl_idname = "vitrail.relight"
    bl_label = "Relight Windows"
    bl_options = {"REGISTER", "UNDO"}

    material: StringProperty(name="Material", description="Only this material's nodes (default: all)")
    force: BoolProperty(name="Force", default=False, description="Recompute even if nothing changed")

    def execute(self, context):
        from . import cache

        if self.force:
            cache.clear()
            node_mod._image_keys.clear()
        scene = context.scene
        count = errors = 0
        for mat, node in list(node_mod.iter_nodes()):
            if self.material and mat.name != self.material:
                continue
            handlers.relight_node(node, scene)
            count += 1
            errors += node.status_level == "ERROR"
        if self.material and count == 0:
            self.report({"ERROR"}, f"material '{self.material}' has no Vitrail Window node")
            return {"CANCELLED"}
        level = {"WARNING"} if errors else {"INFO"}
        self.report(level, f"relit {count} window(s)" + (f", {errors} with errors (see the nodes)" if errors else ""))
        return {"FINISHED"}


class VITRAIL_OT_recover(_JobOperator, bpy.types.Operator):
    """Recover a window's LTM from a capture manifest (eq. 7, or eqs. 10-11 with a dictionary)"""

    bl_idname = "vitrail.recover"
    bl_label = "Recover LTM"

    manifest: StringProperty(name="Manifest", subtype="FILE_PATH",
                             description="Capture manifest (.toml/.json, vitrail.load_manifest) or a 'vitrail "
                                         "simulate' manifest.json")
    output: StringProperty(name="Output", subtype="FILE_PATH", description="LTM file to write (.exr)")
    dictionary: StringProperty(name="Dictionary", subtype="FILE_PATH",
                               description="Material dictionary (.exr) for sparse recovery; empty: eq. (7)")
    shift: IntProperty(name="Shift", default=1, min=0, max=4, description="delta of eq. (11)")
    assign: BoolProperty(name="Assign to Node", default=True,
                         description="Set the active Vitrail Window node's LTM file to the result")

    def make_work(self, context):
        manifest = bpy.path.abspath(self.manifest)
        output = bpy.path.abspath(self.output)
        dictionary = bpy.path.abspath(self.dictionary) if self.dictionary else ""
        if not self.manifest or not self.output:
            raise ValueError("give a manifest and an output file")
        shift = int(self.shift)
        return lambda progress: recover(manifest, output, dictionary, shift, progress)

    def missing(self):
        return not self.manifest or not self.output

    def on_success(self, context, message):
        node = _active_window_node(context) if self.assign else None
        if node is not None:
            node.filepath = self.output

    def draw(self, context):
        for p in ("manifest", "output", "dictionary", "shift", "assign"):
            self.layout.prop(self, p)


class VITRAIL_OT_learn_dictionary(_JobOperator, bpy.types.Operator):
    """Learn a material dictionary (Algorithm 1) from LTM files"""

    bl_idname = "vitrail.learn_dictionary"
    bl_label = "Learn Dictionary"

    ltms: StringProperty(name="LTM Files", description="LTM files separated by ';' (default: the active node's)")
    output: StringProperty(name="Output", subtype="FILE_PATH", description="Dictionary file to write (.exr)")
    atoms: IntProperty(name="Atoms", default=256, min=1, max=4096)
    shift: IntProperty(name="Shift", default=1, min=0, max=4)
    epochs: IntProperty(name="Epochs", default=10, min=1, max=1000)
    material: StringProperty(name="Material", description="Name recorded in the dictionary")

    def make_work(self, context):
        paths = [bpy.path.abspath(p.strip()) for p in self.ltms.split(";") if p.strip()]
        if not paths:
            node = _active_window_node(context)
            if node is not None and node.filepath:
                paths = [bpy.path.abspath(node.filepath)]
        if not self.output:
            raise ValueError("give an output file")
        output = bpy.path.abspath(self.output)
        atoms, shift, epochs, material = int(self.atoms), int(self.shift), int(self.epochs), self.material
        return lambda progress: learn(paths, output, atoms, shift, epochs, material, progress)

    def missing(self):
        return not self.output

    def draw(self, context):
        for p in ("ltms", "output", "atoms", "shift", "epochs", "material"):
            self.layout.prop(self, p)


CLASSES = (VITRAIL_OT_relight, VITRAIL_OT_recover, VITRAIL_OT_learn_dictionary)
