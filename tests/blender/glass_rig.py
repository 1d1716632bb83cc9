"""A Cycles rig of stained glass in front of a light plane, for measuring calibration and recovery
on physics VITRAIL did not write (issue 16, item 3).

The scene (world units; +Z is the light plane's normal, toward the camera):

* the **light plane**: a rectangle at z = 0, ``W_l x H_l`` light pixels of ``pitch`` units each,
  centred on the origin, whose surface emits an image texture of ``W_l x H_l`` float pixels
  (Closest interpolation: every light pixel a flat square; Non-Color: the values pass
  unchanged) at a fixed strength. Row 0 of our frames is the top (+Y) of the plane;
* a **glass slab** of thickness ``thickness`` a gap ``gap`` in front of it (z from ``gap`` to
  ``gap + thickness``), larger than the plane: rough refracting glass (Principled BSDF,
  transmission 1, IOR ``ior``, roughness ``roughness``) in Voronoi panes of different tints,
  with dark lead lines between them (a black diffuse surface on both faces), optionally with a
  little volume scattering inside;
* a black world, nothing else emitting;
* the camera: ``view="ortho"`` an orthographic camera head-on, framing the light plane exactly
  (camera pixel (x, y) sees light position ((x + 1/2) W_l / W_c, (y + 1/2) H_l / H_c) through the
  slab, the default ``BandGeometry`` map); ``view="tilted"`` a perspective camera whose optical
  axis is ``tilt`` degrees from the normal (plus ``yaw`` about the camera's vertical), aimed so
  that the plane's centre is off axis and framed with a lens shift (``camera.data.shift_x/_y``),
  the frame the bounding box of the plane's projected corners (so frame corners see past the
  plane's edges).

Renders are exactly linear in the light frame: fixed seed, no adaptive sampling, no denoising, no
clamping, no light tree, the emitter not importance-sampled (``emission_sampling = 'NONE'``: it is
only reached by BSDF-sampled paths, so a path's throughput does not depend on the emitted values),
world sampling off, filter glossy 0, Standard view transform, no look. The same seed gives the
same paths for every frame, so the rig's transport T is noisy but fixed: ``render(l) = T l`` to
float rounding.

bpy holds one scene: building a rig resets Blender to factory settings (``scenes.empty_scene``),
so one rig lives at a time.
"""
from __future__ import annotations

import math
import os
import tempfile
import time

import numpy as np

import scenes

import bpy  # noqa: E402  (after scenes, which puts the repository root on sys.path)
import mathutils  # noqa: E402


def _link(nt, a, b):
    nt.links.new(a, b)


def _plane_mesh(name, width, height, z=0.0):
    mesh = bpy.data.meshes.new(name)
    w, h = width / 2, height / 2
    mesh.from_pydata([(-w, -h, z), (w, -h, z), (w, h, z), (-w, h, z)], [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, co in zip(uv.data, [(0, 0), (1, 0), (1, 1), (0, 1)]):
        loop.uv = co
    return mesh


def _box_mesh(name, width, height, z0, z1):
    mesh = bpy.data.meshes.new(name)
    w, h = width / 2, height / 2
    verts = [(-w, -h, z0), (w, -h, z0), (w, h, z0), (-w, h, z0),
             (-w, -h, z1), (w, -h, z1), (w, h, z1), (-w, h, z1)]
    faces = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    mesh.from_pydata(verts, [], faces)
    return mesh


class GlassRig:
    """Stained glass on a light plane, rendered by Cycles (CPU) exactly linearly in the light.

    Parameters
    ----------
    light_size : (W_l, H_l)
        Light plane pixels.
    camera_size : (W_c, H_c)
        Camera pixels. For ``view="ortho"`` its aspect must be the light's.
    view : "ortho" | "tilted"
    samples : int
        Cycles samples per pixel (the same paths for every frame).
    seed : int
        Cycles seed.
    pitch : float
        Light pixel size in world units.
    gap, thickness : float
        Slab placement (world units): z in [gap, gap + thickness].
    ior, roughness : float
        The glass's index of refraction and microfacet roughness.
    panes : bool
        Voronoi panes of different tints with lead lines (else one clear pane).
    pane_size : float
        Typical pane size, in light pixels.
    lead_width : float
        Half width of the lead lines, in light pixels.
    scatter_density : float
        Volume scattering density inside the glass (0: none).
    strength : float
        Emission strength of the light plane (fixed).
    tilt, yaw : float
        Degrees: the tilted camera's optical axis from the normal (about X), and about Y.
    off_axis : float
        Degrees the plane's centre lies off the optical axis (what the lens shift frames).
    distance : float
        Camera distance from the plane's centre, in plane widths.
    threads : int
        Cycles threads (FIXED).
    """

    def __init__(self, light_size=(16, 16), camera_size=(32, 32), view="ortho", samples=32, seed=0, *,
                 pitch=0.125, gap=0.3, thickness=0.3, ior=1.5, roughness=0.3, panes=True, pane_size=5.0,
                 lead_width=0.25, scatter_density=0.0, strength=1.0, tilt=30.0, yaw=8.0, off_axis=6.0,
                 distance=1.3, threads=2, max_bounces=8):
        if view not in ("ortho", "tilted"):
            raise ValueError(f"view must be 'ortho' or 'tilted', not {view!r}")
        self.light_size = (int(light_size[0]), int(light_size[1]))
        self.camera_size = (int(camera_size[0]), int(camera_size[1]))
        W_l, H_l = self.light_size
        W_c, H_c = self.camera_size
        if view == "ortho" and W_c * H_l != H_c * W_l:
            raise ValueError(f"an ortho rig's camera {self.camera_size} must have the light's aspect {self.light_size}")
        self.view = view
        self.samples = int(samples)
        self.seed = int(seed)
        self.pitch = float(pitch)
        self.gap = float(gap)
        self.thickness = float(thickness)
        self.ior = float(ior)
        self.roughness = float(roughness)
        self.width = W_l * self.pitch      # light plane extent, world units
        self.height = H_l * self.pitch
        self.frame_times: list[float] = []

        scene = self.scene = scenes.empty_scene()
        self._settings(scene, threads, max_bounces)
        world = bpy.data.worlds.new("Black")
        world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
        world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        world.cycles.sampling_method = "NONE"
        scene.world = world

        self._light_plane(strength)
        self._slab(panes, pane_size, lead_width, scatter_density)
        if view == "ortho":
            self._ortho_camera()
        else:
            self._tilted_camera(tilt, yaw, off_axis, distance)

    # -- scene -----------------------------------------------------------------------------------

    def _settings(self, scene, threads, max_bounces):
        c = scene.cycles
        c.samples = self.samples
        c.seed = self.seed
        c.use_animated_seed = False
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.use_preview_denoising = False
        c.sample_clamp_direct = 0.0
        c.sample_clamp_indirect = 0.0
        c.use_light_tree = False
        c.light_sampling_threshold = 0.0
        c.use_guiding = False
        c.blur_glossy = 0.0
        c.caustics_reflective = True
        c.caustics_refractive = True
        c.max_bounces = max_bounces
        c.transmission_bounces = max_bounces
        c.glossy_bounces = max_bounces
        c.diffuse_bounces = 2
        c.volume_bounces = 2
        c.transparent_max_bounces = 8
        c.use_auto_tile = False
        c.pixel_filter_type = "BOX"
        c.filter_width = 1.0
        scene.render.film_transparent = False
        scene.render.use_persistent_data = False
        scene.render.threads_mode = "FIXED"
        scene.render.threads = threads
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        scene.view_settings.use_curve_mapping = False
        scene.render.use_compositing = False
        scene.render.use_sequencer = False
        scene.render.image_settings.file_format = "OPEN_EXR"
        scene.render.image_settings.color_depth = "32"
        scene.render.image_settings.exr_codec = "ZIP"

    def _light_plane(self, strength):
        W_l, H_l = self.light_size
        img = self.image = bpy.data.images.new("LightPlane", W_l, H_l, alpha=True, float_buffer=True)
        img.colorspace_settings.name = "Non-Color"
        img.alpha_mode = "NONE"
        obj = self.light_plane = bpy.data.objects.new("LightPlane", _plane_mesh("LightPlane", self.width, self.height))
        self.scene.collection.objects.link(obj)
        mat = bpy.data.materials.new("LightPlane")
        mat.cycles.emission_sampling = "NONE"
        obj.data.materials.append(mat)
        nt = mat.node_tree
        for n in list(nt.nodes):
            nt.nodes.remove(n)
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = img
        tex.interpolation = "Closest"
        tex.extension = "EXTEND"
        emit = nt.nodes.new("ShaderNodeEmission")
        emit.inputs["Strength"].default_value = strength
        out = nt.nodes.new("ShaderNodeOutputMaterial")
        out.target = "CYCLES"
        _link(nt, tex.outputs["Color"], emit.inputs["Color"])
        _link(nt, emit.outputs["Emission"], out.inputs["Surface"])
        self.set_frame(np.zeros((H_l, W_l, 1), np.float32))

    def _slab(self, panes, pane_size, lead_width, scatter_density):
        margin = 4 * self.pitch
        z0, z1 = self.gap, self.gap + self.thickness
        obj = self.slab = bpy.data.objects.new(
            "Glass", _box_mesh("Glass", self.width + 2 * margin, self.height + 2 * margin, z0, z1))
        self.scene.collection.objects.link(obj)
        mat = bpy.data.materials.new("StainedGlass")
        mat.cycles.emission_sampling = "NONE"
        obj.data.materials.append(mat)
        nt = mat.node_tree
        for n in list(nt.nodes):
            nt.nodes.remove(n)
        out = nt.nodes.new("ShaderNodeOutputMaterial")
        out.target = "CYCLES"
        glass = nt.nodes.new("ShaderNodeBsdfPrincipled")
        glass.inputs["Transmission Weight"].default_value = 1.0
        glass.inputs["IOR"].default_value = self.ior
        glass.inputs["Roughness"].default_value = self.roughness
        glass.inputs["Base Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        surface = glass.outputs["BSDF"]
        if panes:
            coords = nt.nodes.new("ShaderNodeTexCoord")
            vor = nt.nodes.new("ShaderNodeTexVoronoi")
            vor.voronoi_dimensions = "2D"
            vor.feature = "F1"
            vor.inputs["Scale"].default_value = 1.0 / (pane_size * self.pitch)
            vor.inputs["Randomness"].default_value = 0.8
            _link(nt, coords.outputs["Object"], vor.inputs["Vector"])
            # A tint per pane: its random colour lifted toward white (never darker than 0.3).
            tint = nt.nodes.new("ShaderNodeMix")
            tint.data_type = "RGBA"
            tint.blend_type = "MIX"
            tint.inputs["Factor"].default_value = 0.65
            tint.inputs["A"].default_value = (1.0, 1.0, 1.0, 1.0)
            _link(nt, vor.outputs["Color"], tint.inputs["B"])
            lift = nt.nodes.new("ShaderNodeMix")
            lift.data_type = "RGBA"
            lift.blend_type = "MIX"
            lift.inputs["Factor"].default_value = 0.7
            lift.inputs["A"].default_value = (0.3, 0.3, 0.3, 1.0)
            _link(nt, tint.outputs["Result"], lift.inputs["B"])
            _link(nt, lift.outputs["Result"], glass.inputs["Base Color"])
            # Lead: where the distance to the nearest pane edge is under lead_width.
            edge = nt.nodes.new("ShaderNodeTexVoronoi")
            edge.voronoi_dimensions = "2D"
            edge.feature = "DISTANCE_TO_EDGE"
            edge.inputs["Scale"].default_value = 1.0 / (pane_size * self.pitch)
            edge.inputs["Randomness"].default_value = 0.8
            _link(nt, coords.outputs["Object"], edge.inputs["Vector"])
            is_lead = nt.nodes.new("ShaderNodeMath")
            is_lead.operation = "LESS_THAN"
            # Voronoi distances are in cell units (scaled coordinates).
            is_lead.inputs[1].default_value = lead_width / pane_size
            _link(nt, edge.outputs["Distance"], is_lead.inputs[0])
            lead = nt.nodes.new("ShaderNodeBsdfDiffuse")
            lead.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
            mix = nt.nodes.new("ShaderNodeMixShader")
            _link(nt, is_lead.outputs["Value"], mix.inputs["Fac"])
            _link(nt, glass.outputs["BSDF"], mix.inputs[1])
            _link(nt, lead.outputs["BSDF"], mix.inputs[2])
            surface = mix.outputs["Shader"]
        _link(nt, surface, out.inputs["Surface"])
        if scatter_density > 0:
            vol = nt.nodes.new("ShaderNodeVolumeScatter")
            vol.inputs["Density"].default_value = scatter_density
            vol.inputs["Anisotropy"].default_value = 0.7
            _link(nt, vol.outputs["Volume"], out.inputs["Volume"])

    def _ortho_camera(self):
        W_c, H_c = self.camera_size
        cam = scenes.camera(self.scene, location=(0.0, 0.0, 3.0 * self.width), rotation=(0.0, 0.0, 0.0),
                            lens_type="ORTHO", ortho_scale=self.width, size=(W_c, H_c))
        cam.data.clip_end = 10 * self.width
        self.camera = cam

    def _tilted_camera(self, tilt, yaw, off_axis, distance):
        """Optical axis ``tilt`` (about X) and ``yaw`` (about Y) degrees from the plane's normal; the
        plane's centre ``off_axis`` degrees further along the tilt, framed with a lens shift."""
        W_c, H_c = self.camera_size
        rot = mathutils.Euler((math.radians(tilt), math.radians(yaw), 0.0), "XYZ")
        sight = mathutils.Euler((math.radians(tilt + off_axis), math.radians(yaw), 0.0), "XYZ")
        back = sight.to_matrix() @ mathutils.Vector((0.0, 0.0, 1.0))   # from the centre toward the camera
        location = back * (distance * self.width)
        cam = scenes.camera(self.scene, location=tuple(location), rotation=tuple(rot), lens_type="PERSP",
                            fov=math.radians(30.0), size=(W_c, H_c))
        cam.data.sensor_fit = "AUTO"
        cam.data.clip_end = 10 * distance * self.width
        self.camera = cam
        # Frame the bounding box of the plane's corners on the tangent plane (x/-z, y/-z).
        bpy.context.view_layer.update()
        to_cam = cam.matrix_world.inverted()
        pts = []
        for sx in (-1, 1):
            for sy in (-1, 1):
                p = to_cam @ mathutils.Vector((sx * self.width / 2, sy * self.height / 2, 0.0))
                pts.append((p.x / -p.z, p.y / -p.z))
        pts = np.array(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        span_x = max(hi[0] - lo[0], (hi[1] - lo[1]) * W_c / H_c)   # frame width on the tangent plane
        big = max(W_c, H_c)
        span_big = span_x * big / W_c                              # the larger dimension's extent
        cam.data.angle = 2 * math.atan(span_big / 2)               # AUTO fit: angle spans the larger side
        centre = (lo + hi) / 2
        cam.data.shift_x = float(centre[0] / span_big)             # shifts: fractions of the larger side
        cam.data.shift_y = float(centre[1] / span_big)
        self.tilt_degrees = math.degrees(math.acos(max(-1.0, min(1.0, -(rot.to_matrix() @ mathutils.Vector((0, 0, -1))).z))))

    # -- frames ----------------------------------------------------------------------------------

    def set_frame(self, frame):
        """Shows ``frame`` (H_l, W_l, 1 or 3), row 0 the top of the plane, on the light plane."""
        W_l, H_l = self.light_size
        f = np.asarray(frame, np.float32)
        if f.ndim == 2:
            f = f[..., None]
        if f.shape[:2] != (H_l, W_l) or f.shape[2] not in (1, 3):
            raise ValueError(f"a frame must be ({H_l}, {W_l}, 1 or 3), not {f.shape}")
        rgba = np.ones((H_l, W_l, 4), np.float32)
        rgba[..., :3] = f
        self.image.pixels.foreach_set(rgba[::-1].ravel())   # Blender's rows start at the bottom
        self.image.update()

    def render(self, frames) -> np.ndarray:
        """Renders each frame of ``frames`` (Q, H_l, W_l, C), C = 1 (grey) or 3, float; returns
        (Q, H_c, W_c, 3) float32 scene-linear radiance, row 0 the top of the camera image."""
        frames = np.asarray(frames, np.float32)
        if frames.ndim == 3:
            frames = frames[..., None]
        W_c, H_c = self.camera_size
        out = np.empty((len(frames), H_c, W_c, 3), np.float32)
        fd, path = tempfile.mkstemp(suffix=".exr")
        os.close(fd)
        try:
            for q, f in enumerate(frames):
                t0 = time.perf_counter()
                self.set_frame(f)
                self.scene.cycles.samples = self.samples
                assert "FINISHED" in bpy.ops.render.render(write_still=False)
                bpy.data.images["Render Result"].save_render(path, scene=self.scene)
                img = scenes.read_exr(path)
                if img.shape[:2] != (H_c, W_c):
                    raise RuntimeError(f"rendered {img.shape[:2]}, expected {(H_c, W_c)}")
                out[q] = img[..., :3]
                self.frame_times.append(time.perf_counter() - t0)
        finally:
            os.remove(path)
        return out

    def seconds_per_frame(self) -> float:
        return float(np.median(self.frame_times)) if self.frame_times else float("nan")

    def render_basis(self, batch=None) -> np.ndarray:
        """The rig's transport measured one light pixel at a time: T as (H_c, W_c, 3, H_l, W_l),
        T[y, x, c, v, u] the response of camera pixel (x, y), channel c, to light pixel (u, v) at
        1. W_l H_l renders."""
        W_l, H_l = self.light_size
        W_c, H_c = self.camera_size
        T = np.empty((H_c, W_c, 3, H_l, W_l), np.float32)
        for v in range(H_l):
            frames = np.zeros((W_l, H_l, W_l, 1), np.float32)
            frames[np.arange(W_l), v, np.arange(W_l)] = 1.0
            Y = self.render(frames)                      # (W_l, H_c, W_c, 3)
            T[:, :, :, v, :] = Y.transpose(1, 2, 3, 0)
        return T

    # -- geometry --------------------------------------------------------------------------------

    def camera_rays(self):
        """Origins and unit directions (H_c, W_c, 3) of the rays through camera pixel centres."""
        W_c, H_c = self.camera_size
        cam = self.camera
        bpy.context.view_layer.update()
        frame = [cam.matrix_world @ v for v in cam.data.view_frame(scene=self.scene)]
        # view_frame: top-right, bottom-right, bottom-left, top-left (world coordinates).
        tr, br, bl, tl = (np.array(v) for v in frame)
        s = ((np.arange(W_c) + 0.5) / W_c)[None, :, None]
        t = ((np.arange(H_c) + 0.5) / H_c)[:, None, None]
        top = tl + (tr - tl) * s
        bottom = bl + (br - bl) * s
        on_frame = top + (bottom - top) * t                  # (H_c, W_c, 3), row 0 the top
        eye = np.array(cam.matrix_world.translation)
        if cam.data.type == "ORTHO":
            axis = np.array(cam.matrix_world.to_3x3() @ mathutils.Vector((0, 0, -1)))
            dirs = np.broadcast_to(axis, on_frame.shape).copy()
            origins = on_frame
        else:
            dirs = on_frame - eye
            dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
            origins = np.broadcast_to(eye, on_frame.shape).copy()
        return origins, dirs

    def _to_light(self, points):
        """World points on z = 0 → light positions (u, v) in light pixels (row 0 at the top)."""
        W_l, H_l = self.light_size
        u = (points[..., 0] + self.width / 2) / self.pitch
        v = (self.height / 2 - points[..., 1]) / self.pitch
        return np.stack([u, v], axis=-1)

    def pinhole_map(self) -> np.ndarray:
        """(H_c, W_c, 2): where each camera pixel centre's ray meets the light plane with no glass."""
        o, d = self.camera_rays()
        t = -o[..., 2] / d[..., 2]
        return self._to_light(o + d * t[..., None])

    def traced_map(self) -> np.ndarray:
        """(H_c, W_c, 2): where each camera pixel centre's ray meets the light plane through the slab
        taken as smooth (Snell's law at its two parallel faces): the centre of each pixel's blur."""
        o, d = self.camera_rays()
        z1 = self.gap + self.thickness
        t = (z1 - o[..., 2]) / d[..., 2]
        p = o + d * t[..., None]                     # on the slab's front face
        n = np.array([0.0, 0.0, 1.0])
        cos_i = -(d @ n)
        eta = 1.0 / self.ior
        k = 1 - eta ** 2 * (1 - cos_i ** 2)
        d_in = eta * d + (eta * cos_i - np.sqrt(k))[..., None] * n
        t = -self.thickness / d_in[..., 2]
        p = p + d_in * t[..., None]                  # on the back face, z = gap
        d_out = d                                    # parallel faces: the direction is restored
        t = -p[..., 2] / d_out[..., 2]
        return self._to_light(p + d_out * t[..., None])

    def light_to_camera(self, u, v):
        """Camera position (x, y), in camera pixels (centres at +1/2), of light position (u, v)
        seen with no glass (the head-on slab does not move it in the ortho view)."""
        from bpy_extras.object_utils import world_to_camera_view

        W_c, H_c = self.camera_size
        p = mathutils.Vector((u * self.pitch - self.width / 2, self.height / 2 - v * self.pitch, 0.0))
        ndc = world_to_camera_view(self.scene, self.camera, p)
        return ndc.x * W_c, (1 - ndc.y) * H_c


# -- analysis helpers (numpy only) ---------------------------------------------------------------

def centroid(image, threshold=0.0):
    """Intensity centroid (x, y) of an image (H, W[, C]), in pixel units with centres at +1/2."""
    a = np.asarray(image, np.float64)
    if a.ndim == 3:
        a = a.sum(axis=2)
    a = np.where(a > threshold * a.max(), a, 0.0)
    ys, xs = np.mgrid[0:a.shape[0], 0:a.shape[1]] + 0.5
    s = a.sum()
    return float((a * xs).sum() / s), float((a * ys).sum() / s)


def energy_radius(image, centre, fraction):
    """The radius (pixels) about ``centre`` (x, y) holding ``fraction`` of the image's energy."""
    a = np.asarray(image, np.float64)
    if a.ndim == 3:
        a = a.sum(axis=2)
    ys, xs = np.mgrid[0:a.shape[0], 0:a.shape[1]] + 0.5
    r = np.hypot(xs - centre[0], ys - centre[1]).ravel()
    order = np.argsort(r)
    cum = np.cumsum(a.ravel()[order])
    return float(r[order][np.searchsorted(cum, fraction * cum[-1])])


def fit_affine(src, dst):
    """Least-squares affine map src (n, 2) → dst (n, 2): returns (a, b, c, d, e, f) with
    dst_x = a x + b y + c, dst_y = d x + e y + f, and the residuals (n, 2)."""
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)
    A = np.column_stack([src, np.ones(len(src))])
    coef, *_ = np.linalg.lstsq(A, dst, rcond=None)     # (3, 2)
    res = A @ coef - dst
    return tuple(float(v) for v in (*coef[:, 0], *coef[:, 1])), res


def fit_homography(src, dst):
    """Least-squares (DLT, normalised) homography src (n, 2) → dst (n, 2): returns the 3x3 matrix and
    the residuals (n, 2)."""
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)

    def norm(p):
        m = p.mean(axis=0)
        s = np.sqrt(2) / np.mean(np.linalg.norm(p - m, axis=1))
        return np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1]])

    Ns, Nd = norm(src), norm(dst)
    ps = np.column_stack([src, np.ones(len(src))]) @ Ns.T
    pd = np.column_stack([dst, np.ones(len(dst))]) @ Nd.T
    rows = []
    for (x, y, _), (u, v, _) in zip(ps, pd):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    _, _, vt = np.linalg.svd(np.array(rows))
    Hn = vt[-1].reshape(3, 3)
    H = np.linalg.inv(Nd) @ Hn @ Ns
    H /= H[2, 2]
    return H, apply_homography(H, src) - dst


def apply_homography(H, pts):
    p = np.column_stack([np.asarray(pts, np.float64).reshape(-1, 2), np.ones(len(np.asarray(pts).reshape(-1, 2)))]) @ H.T
    return p[:, :2] / p[:, 2:3]


def window_energy(T, light_map, widths=(1, 3, 5, 7, 9)):
    """Share of each camera pixel's transport inside the w x w window about its anchor.

    ``T`` (H_c, W_c, C, H_l, W_l) as from ``GlassRig.render_basis``; ``light_map`` (H_c, W_c, 2)
    the light position (u, v) of each camera pixel centre (anchor = floor). Only pixels whose
    widest window lies inside the light plane and that see light count. Returns {w: shares (n,)}."""
    H_c, W_c, C, H_l, W_l = T.shape
    total = T.sum(axis=(2, 3, 4))
    anchors = np.floor(light_map).astype(int)
    hmax = max(widths) // 2
    out = {w: [] for w in widths}
    for y in range(H_c):
        for x in range(W_c):
            ax, ay = anchors[y, x]
            if not (hmax <= ax < W_l - hmax and hmax <= ay < H_l - hmax) or total[y, x] <= 0:
                continue
            for w in widths:
                h = w // 2
                out[w].append(T[y, x, :, ay - h:ay + h + 1, ax - h:ax + h + 1].sum() / total[y, x])
    return {w: np.array(v) for w, v in out.items()}


def transport_centroids(T):
    """(H_c, W_c, 2): the light position (u, v), light pixels with centres at +1/2, that each camera
    pixel's transport row is centred on (NaN where the row is empty) — the measured map."""
    H_c, W_c, C, H_l, W_l = T.shape
    w = T.sum(axis=2).astype(np.float64)                  # (H_c, W_c, H_l, W_l)
    tot = w.sum(axis=(2, 3))
    vs, us = np.mgrid[0:H_l, 0:W_l] + 0.5
    with np.errstate(invalid="ignore", divide="ignore"):
        u = (w * us).sum(axis=(2, 3)) / tot
        v = (w * vs).sum(axis=(2, 3)) / tot
    return np.stack([u, v], axis=-1)
