"""The extension package as a Blender user gets it: scripts/build_addon.py's portable zip (manifest
at the root, the manylinux_2_28 vitrail wheel it names) installs into a plain bpy environment
through Blender's own extension operator, brings its own ``vitrail`` module that needs nothing
outside the manylinux allow-list, registers, renders, and disables cleanly.

The zip is ``$VITRAIL_ADDON_ZIP`` when set (scripts/run_tests.sh builds it once for CI), else it is
built here (the portable build is incremental and its dependencies are cached, so a rerun is quick).
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import tomllib
import zipfile

import numpy as np
import pytest

import scenes

ROOT = scenes.ROOT
sys.path.insert(0, os.path.join(ROOT, "scripts"))
import build_addon  # noqa: E402

#: What a manylinux wheel may load from the system (PEP 600's allow-list) and the loader itself.
ALLOWED = {"libc.so.6", "libm.so.6", "libpthread.so.0", "libdl.so.2", "librt.so.1", "libstdc++.so.6",
           "libgcc_s.so.1", "libz.so.1", "ld-linux-x86-64.so.2", "linux-vdso.so.1"}


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory):
    given = os.path.abspath(os.environ["VITRAIL_ADDON_ZIP"]) if os.environ.get("VITRAIL_ADDON_ZIP") else ""
    if given:
        assert os.path.isfile(given), f"VITRAIL_ADDON_ZIP={given}: no such file"
        return given
    out = str(tmp_path_factory.mktemp("dist") / "vitrail-blender.zip")
    assert build_addon.main(["--out", out]) == 0
    return out


@pytest.fixture(scope="module")
def bundled_wheel(extension_zip, tmp_path_factory):
    with zipfile.ZipFile(extension_zip) as z:
        (wheel,) = tomllib.loads(z.read("blender_manifest.toml").decode())["wheels"]
        path = str(tmp_path_factory.mktemp("wheel") / os.path.basename(wheel))
        with open(path, "wb") as f:
            f.write(z.read(wheel.removeprefix("./")))
    return path


def test_zip_layout_and_manifest(extension_zip):
    with zipfile.ZipFile(extension_zip) as z:
        names = set(z.namelist())
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
        assert {"__init__.py", "node.py", "sky.py", "cache.py", "handlers.py", "operators.py", "colour.py", "lod.py"} <= names
        assert manifest["type"] == "add-on" and manifest["id"] == "vitrail"
        assert manifest["blender_version_min"] == "4.2.0" and "files" in manifest["permissions"]
        (wheel,) = manifest["wheels"]
        arc = wheel.removeprefix("./")
        assert arc in names and arc.endswith("-cp311-cp311-manylinux_2_28_x86_64.whl")
        with z.open(arc) as wf, zipfile.ZipFile(wf) as w:
            inner = w.namelist()
            # Both builds of the module (x86-64-v2 and -v3), the colour config beside them.
            assert any(re.fullmatch(r"vitrail/_vitrail\.cpython-311.*\.so", n) for n in inner), inner
            assert any(re.fullmatch(r"vitrail/_vitrail_v3\.cpython-311.*\.so", n) for n in inner), inner
            assert {"vitrail/__init__.py", "vitrail/_native.py", "vitrail/ocio_configs/vitrail.ocio"} <= set(inner)
            assert not [n for n in inner if n.startswith("vitrail.libs/")]  # nothing had to be grafted
            record = w.read("vitrail-0.1.0.dist-info/RECORD").decode()
            assert all(n in record for n in inner)
    assert os.path.getsize(extension_zip) <= 40 * 2**20


def test_auditwheel_accepts_the_wheel_for_manylinux_2_28(bundled_wheel):
    proc = subprocess.run([sys.executable, "-m", "auditwheel", "show", bundled_wheel], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout
    text = " ".join(proc.stdout.split())
    # The most compatible tag the wheel qualifies for: glibc 2.28 or older (measured: 2.27).
    tag = re.search(r'consistent with the following platform tag: "manylinux_(\d+)_(\d+)_x86_64"', text)
    assert tag and (int(tag.group(1)), int(tag.group(2))) <= (2, 28), proc.stdout
    libs = set(re.findall(r"(lib[\w+.-]+\.so[.\d]*) with versions", text))
    assert libs <= ALLOWED, libs


INSTALL = r"""
import os, sys
# Only the extension may provide vitrail: drop the developer build tree from the path.
sys.path[:] = [p for p in sys.path if not p.rstrip('/').endswith('/python') or 'site-packages' in p]
sys.modules.pop('vitrail', None)
import bpy, addon_utils
res = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo='user_default', enable_on_install=True)
assert res == {'FINISHED'}, res
mod = 'bl_ext.user_default.vitrail'
assert addon_utils.check(mod)[1], 'not enabled'
assert bpy.types.Node.bl_rna_get_subclass_py('ShaderNodeVitrailWindow') is not None
import vitrail, vitrail._native
assert os.path.realpath(vitrail.__file__).startswith(os.path.realpath(os.environ['BLENDER_USER_RESOURCES'])), vitrail.__file__
ltm = vitrail.load(sys.argv[2])
mat = bpy.data.materials.new('G')
node = mat.node_tree.nodes.new('ShaderNodeVitrailWindow')
node.filepath = sys.argv[2]
assert node.status_level in ('OK', 'WARNING'), node.status
bpy.ops.preferences.addon_disable(module=mod)
assert bpy.types.Node.bl_rna_get_subclass_py('ShaderNodeVitrailWindow') is None
bpy.ops.preferences.addon_enable(module=mod)
assert bpy.types.Node.bl_rna_get_subclass_py('ShaderNodeVitrailWindow') is not None
# The extension's module reads and writes OpenEXR images itself (no OpenImageIO), and refuses
# other formats naming the file.
import numpy as np
img = np.random.default_rng(0).random((5, 7, 3)).astype(np.float32)
exr = os.path.join(os.getcwd(), 'image.exr')
vitrail.write_image(exr, img)
assert np.array_equal(vitrail.read_image(exr), img)
png = os.path.join(os.getcwd(), 'image.png')
try:
    vitrail.write_image(png, img)
    raise SystemExit('a PNG was written without OpenImageIO')
except OSError as exc:
    assert 'image.png' in str(exc) and 'OpenEXR' in str(exc), exc
print('MODULE', vitrail._vitrail.__file__, vitrail._native.variant())
print('INSTALLED', vitrail.__file__)
"""


def _run_in_fresh_bpy(script, args, tmp_path):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender"), PYTHONPATH="")
    proc = subprocess.run([sys.executable, "-c", script, *args], env=env, cwd=str(tmp_path),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-4000:]
    return proc.stdout


def test_installs_registers_and_loads_nothing_outside_the_allow_list(extension_zip, ltm_file, tmp_path):
    path, _ltm = ltm_file
    out = _run_in_fresh_bpy(INSTALL, [extension_zip, path], tmp_path)
    assert "INSTALLED" in out
    module = re.search(r"^MODULE (\S+) (\S+)$", out, re.M)
    # This machine has AVX2/FMA/F16C: the x86-64-v3 build is the one loaded.
    assert module and module.group(2) == "x86-64-v3", out[-2000:]
    # Blender installs an extension's wheels under extensions/.local (hidden: walked, not globbed).
    objects = [os.path.join(d, f) for d, _dirs, files in os.walk(tmp_path / "blender") for f in files
               if ".so" in f and (f.endswith(".so") or ".so." in f)]
    assert any(o.endswith(".so") and "_vitrail_v3" in o for o in objects), objects
    for so in objects:
        needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]",
                            subprocess.run(["readelf", "-d", so], stdout=subprocess.PIPE, text=True).stdout)
        assert set(needed) <= ALLOWED, (so, sorted(set(needed) - ALLOWED))
        resolved = subprocess.run(["ldd", so], stdout=subprocess.PIPE, text=True).stdout
        for line in resolved.splitlines():
            name = line.strip().split()[0]
            assert os.path.basename(name) in ALLOWED, (so, line)
        symbols = subprocess.run(["objdump", "-T", so], stdout=subprocess.PIPE, text=True).stdout
        glibc = [tuple(int(x) for x in v.split(".")) for v in re.findall(r"GLIBC_([0-9.]+)", symbols)]
        assert max(glibc) <= (2, 28), (so, max(glibc))
        assert "GLIBCXX_" not in symbols and "CXXABI_" not in symbols  # libc++ is inside
        # Only the module's entry point is exported: the static OpenEXR/OCIO/libc++ stay private.
        exported = [l.split()[-1] for l in symbols.splitlines() if " DF .text" in l or " g    DF" in l]
        assert [e for e in exported if e.startswith("PyInit_")] and all(e.startswith("PyInit_") for e in exported), \
            exported[:20]


WORKFLOW = r"""
import math, os, sys
sys.path[:] = [p for p in sys.path if not p.rstrip('/').endswith('/python') or 'site-packages' in p]
sys.modules.pop('vitrail', None)
import bpy, numpy as np
zip_path, ltm_path, hdri, out = sys.argv[1:5]
bpy.ops.wm.read_factory_settings(use_empty=True)  # an empty scene (before the install: it resets add-ons)
assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo='user_default', enable_on_install=True) == {'FINISHED'}
import vitrail
ltm = vitrail.load(ltm_path)
w_c, h_c = ltm.geometry.camera_size
scene = bpy.context.scene
# The README's steps: an Environment Texture World ...
world = bpy.data.worlds.new('Sky'); scene.world = world
nt = world.node_tree
env = nt.nodes.new('ShaderNodeTexEnvironment'); env.image = bpy.data.images.load(hdri)
nt.links.new(env.outputs['Color'], nt.nodes['Background'].inputs['Color'])
# ... a plane stood up as the window (facing -Y, the sky behind it along +Y) ...
bpy.ops.mesh.primitive_plane_add(size=2.0, location=(0, 0, 0), rotation=(math.pi / 2, 0, 0))
window = bpy.context.active_object
mat = bpy.data.materials.new('Glass'); window.data.materials.append(mat)
tree = mat.node_tree
tree.nodes.remove(tree.nodes['Principled BSDF'])
# ... the node added as the Add menu does (Shader Editor > Add > Texture > Vitrail Window), feeding an
# Emission shader.
win = bpy.context.window
area = win.screen.areas[0]
area.type = 'NODE_EDITOR'
area.ui_type = 'ShaderNodeTree'
space = area.spaces.active
space.node_tree = tree
region = [rg for rg in area.regions if rg.type == 'WINDOW'][0]
with bpy.context.temp_override(window=win, area=area, region=region, space_data=space):
    assert bpy.ops.node.add_node(type='ShaderNodeVitrailWindow', use_transform=False) == {'FINISHED'}
(node,) = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeVitrailWindow']
node.filepath = ltm_path
node.precision = 'FLOAT32'
emission = tree.nodes.new('ShaderNodeEmission')
tree.links.new(node.outputs['Color'], emission.inputs['Color'])
tree.links.new(emission.outputs['Emission'], tree.nodes['Material Output'].inputs['Surface'])
assert node.status_level == 'OK', node.status
# An orthographic camera that sees exactly the window, one render pixel per LTM pixel: each pixel
# averages the node's (bilinearly interpolated) image over one texel's square.
cam = bpy.data.objects.new('Cam', bpy.data.cameras.new('Cam'))
cam.data.type = 'ORTHO'; cam.data.ortho_scale = 2.0
cam.location = (0, -5, 0); cam.rotation_euler = (math.pi / 2, 0, 0)
scene.collection.objects.link(cam); scene.camera = cam
r = scene.render
r.engine = 'CYCLES'; r.resolution_x, r.resolution_y, r.resolution_percentage = w_c, h_c, 100
scene.cycles.device = 'CPU'; scene.cycles.samples = 16; scene.cycles.use_denoising = False
scene.cycles.use_adaptive_sampling = False; scene.cycles.pixel_filter_type = 'BOX'; scene.cycles.filter_width = 1.0
scene.cycles.seed = 0
scene.view_settings.view_transform = 'Standard'
r.image_settings.file_format = 'OPEN_EXR'; r.image_settings.color_depth = '32'; r.filepath = out
bpy.ops.render.render(write_still=True)
print('RENDERED', node.field_of_view, node.sky_samples)
"""


def _pixel_box_of_bilinear(image: np.ndarray) -> np.ndarray:
    p = np.pad(image, ((1, 1), (1, 1), (0, 0)), mode="edge")
    rows = (p[:-2] + 6 * p[1:-1] + p[2:]) / 8
    return (rows[:, :-2] + 6 * rows[:, 1:-1] + rows[:, 2:]) / 8


def test_real_workflow_render_matches_the_library_relight(extension_zip, tmp_path):
    """Fresh bpy, the zip installed, a scene built by the README's steps, rendered with Cycles: the
    window's pixels against ``ltm.relight`` of the same sky computed here, outside Blender."""
    import vitrail
    import vitrail.simulate as sim

    ltm_path = str(tmp_path / "window.exr")
    ltm = scenes.make_ltm(ltm_path, camera=(48, 48), light=(24, 24), window=5, seed=3)
    hdri = scenes.hdri("courtyard")
    out = str(tmp_path / "render.exr")
    text = _run_in_fresh_bpy(WORKFLOW, [extension_zip, ltm_path, hdri, out], tmp_path)
    fov, samples = re.search(r"^RENDERED (\S+) (\d+)$", text, re.M).groups()
    fov, samples = float(fov), int(samples)
    rendered = scenes.read_exr(out)[..., :3]
    # The same sky outside Blender: the HDRI read by the library, behind a window facing -Y.
    env = sim.load_hdri(hdri)
    g = ltm.geometry
    env = sim.prefilter_environment(env, fov / g.light_size[0], samples)
    light = sim.sample_light_plane(env, g.light_size, normal=(0, 1, 0), up=(0, 0, 1), fov=math.degrees(fov),
                                   samples=samples)
    # What a pixel sees: the mean of the image's bilinear interpolation over one texel's square,
    # which is the texels filtered by [1/8, 3/4, 1/8] on each axis (edges extended, as the node's
    # texture is).
    expected = _pixel_box_of_bilinear(ltm.relight(light))
    peak = float(expected.max())
    psnr = 10 * math.log10(peak ** 2 / float(np.mean((rendered - expected) ** 2)))
    assert psnr >= 40.0, psnr
    # A turned sky would not match: the comparison has teeth.
    turned = _pixel_box_of_bilinear(ltm.relight(sim.sample_light_plane(env, g.light_size, normal=(1, 0, 0),
                                                                       up=(0, 0, 1), fov=math.degrees(fov),
                                                                       samples=samples)))
    assert 10 * math.log10(peak ** 2 / float(np.mean((rendered - turned) ** 2))) < psnr - 10
