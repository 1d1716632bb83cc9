"""The extension package: scripts/build_addon.py's zip (manifest at the root, the vitrail wheel it
names) installs into a plain bpy environment like Blender installs extensions, registers, brings
its own ``vitrail`` module, and disables cleanly."""
from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import zipfile

import pytest

import scenes

ROOT = scenes.ROOT
sys.path.insert(0, os.path.join(ROOT, "scripts"))
import build_addon  # noqa: E402


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory):
    import vitrail

    # The build tree of the vitrail module this interpreter runs: <build>/python/vitrail.
    build_dir = os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(vitrail._vitrail.__file__))))
    out = str(tmp_path_factory.mktemp("dist") / "vitrail-blender.zip")
    assert build_addon.main(["--build-dir", build_dir, "--out", out]) == 0
    return out


def test_zip_layout_and_manifest(extension_zip):
    with zipfile.ZipFile(extension_zip) as z:
        names = set(z.namelist())
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
        assert {"__init__.py", "node.py", "sky.py", "cache.py", "handlers.py", "operators.py", "colour.py", "lod.py"} <= names
        assert manifest["type"] == "add-on" and manifest["id"] == "vitrail"
        assert manifest["blender_version_min"] == "4.2.0" and "files" in manifest["permissions"]
        (wheel,) = manifest["wheels"]
        arc = wheel.removeprefix("./")
        assert arc in names and arc.endswith("-cp311-cp311-linux_x86_64.whl")
        with z.open(arc) as wf, zipfile.ZipFile(wf) as w:
            inner = w.namelist()
            assert any(n.startswith("vitrail/_vitrail.cpython-311") and n.endswith(".so") for n in inner)
            assert "vitrail/__init__.py" in inner
            record = w.read("vitrail-0.1.0.dist-info/RECORD").decode()
            assert all(n in record for n in inner)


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
import vitrail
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
print('INSTALLED', vitrail.__file__)
"""


def test_installs_registers_and_brings_vitrail(extension_zip, ltm_file, tmp_path):
    path, _ltm = ltm_file
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender"), PYTHONPATH="")
    proc = subprocess.run([sys.executable, "-c", INSTALL, extension_zip, path], env=env, cwd=str(tmp_path),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300)
    assert proc.returncode == 0 and "INSTALLED" in proc.stdout, proc.stdout[-4000:]
