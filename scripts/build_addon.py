#!/usr/bin/env python3
"""Packages the Blender extension: blender_addon/ plus a wheel of the vitrail module → one .zip.

    .venv/bin/python scripts/build_addon.py                      # wheel from the build tree (seconds)
    .venv/bin/python scripts/build_addon.py --build-dir build-x  # another build tree
    .venv/bin/python scripts/build_addon.py --pip                # wheel by `pip wheel` (scikit-build-core; minutes)

Install the result in Blender with Edit ▸ Preferences ▸ Get Extensions ▸ Install from Disk, or
``blender --command extension install-file -r user_default dist/vitrail-blender-<version>.zip``.

The default wheel is assembled from an already-built tree: the package ``<build>/python/vitrail``
(the compiled ``_vitrail`` extension and the pure-Python files, linked from ``python/vitrail``) with the standard wheel metadata (PEP 427:
WHEEL, METADATA, RECORD with sha256 digests). It links against the system's OpenEXR, OCIO and
OIIO libraries like the build tree does, so it suits machines that have them (the Debian 12
packages of scripts/bootstrap.sh); ``--pip`` builds the same package through pyproject.toml.
The manifest's ``wheels`` entry is rewritten to the wheel actually bundled.
"""
from __future__ import annotations

import argparse
import base64
import hashlib
import os
import re
import subprocess
import sys
import sysconfig
import tempfile
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON = os.path.join(ROOT, "blender_addon")
EXCLUDE_DIRS = {"__pycache__", ".git", "wheels"}


def project_version() -> str:
    with open(os.path.join(ROOT, "pyproject.toml"), encoding="utf-8") as f:
        m = re.search(r'^version\s*=\s*"([^"]+)"', f.read(), re.M)
    if not m:
        raise SystemExit("pyproject.toml: no version")
    return m.group(1)


def wheel_tag(so_name: str) -> str:
    """cp311-cp311-linux_x86_64 from the extension's file name and this interpreter's platform."""
    m = re.search(r"\.cpython-(\d+)-", so_name)
    if not m:
        raise SystemExit(f"{so_name}: not a CPython extension module name")
    py = f"cp{m.group(1)}"
    plat = sysconfig.get_platform().replace("-", "_").replace(".", "_")
    return f"{py}-{py}-{plat}"


def _record_line(arcname: str, data: bytes) -> str:
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{arcname},sha256={digest},{len(data)}"


def wheel_from_build(build_dir: str, out_dir: str) -> str:
    """Assembles a wheel of the vitrail package found in ``build_dir``/python/vitrail; returns its path."""
    pkg = os.path.join(build_dir, "python", "vitrail")
    if not os.path.isdir(pkg):
        raise SystemExit(f"{pkg}: no built vitrail package (build the project first, e.g. scripts/bootstrap.sh)")
    sos = [f for f in os.listdir(pkg) if f.startswith("_vitrail.") and f.endswith(".so")]
    if len(sos) != 1:
        raise SystemExit(f"{pkg}: expected one compiled _vitrail extension, found {sos or 'none'}")
    version = project_version()
    tag = wheel_tag(sos[0])
    name = f"vitrail-{version}-{tag}.whl"
    dist_info = f"vitrail-{version}.dist-info"
    # Exactly the package the build tree imports (its .py files are links to python/vitrail).
    files = []
    for dirpath, dirnames, filenames in os.walk(pkg, followlinks=True):
        dirnames[:] = sorted(d for d in dirnames if d not in EXCLUDE_DIRS)
        for fn in sorted(filenames):
            if not (fn.endswith((".py", ".pyi", "py.typed")) or fn == sos[0]):
                continue
            full = os.path.join(dirpath, fn)
            files.append((os.path.join("vitrail", os.path.relpath(full, pkg)).replace(os.sep, "/"), full))
    meta = {
        f"{dist_info}/WHEEL": (f"Wheel-Version: 1.0\nGenerator: vitrail build_addon.py\nRoot-Is-Purelib: false\n"
                               f"Tag: {tag}\n").encode(),
        f"{dist_info}/METADATA": (f"Metadata-Version: 2.1\nName: vitrail\nVersion: {version}\n"
                                  f"Summary: Digitise stained-glass windows as banded light transport matrices\n"
                                  f"Requires-Python: >=3.9\nRequires-Dist: numpy>=1.23\n").encode(),
        f"{dist_info}/top_level.txt": b"vitrail\n",
    }
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, name)
    records = []
    with zipfile.ZipFile(path + ".tmp", "w", zipfile.ZIP_DEFLATED) as z:
        for arc, full in files:
            with open(full, "rb") as f:
                data = f.read()
            info = zipfile.ZipInfo(arc, date_time=(2020, 1, 1, 0, 0, 0))
            info.external_attr = (0o755 if arc.endswith(".so") else 0o644) << 16
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, data)
            records.append(_record_line(arc, data))
        for arc, data in meta.items():
            z.writestr(zipfile.ZipInfo(arc, date_time=(2020, 1, 1, 0, 0, 0)), data)
            records.append(_record_line(arc, data))
        records.append(f"{dist_info}/RECORD,,")
        z.writestr(zipfile.ZipInfo(f"{dist_info}/RECORD", date_time=(2020, 1, 1, 0, 0, 0)),
                   ("\n".join(records) + "\n").encode())
    os.replace(path + ".tmp", path)
    return path


def wheel_by_pip(out_dir: str) -> str:
    before = set(os.listdir(out_dir)) if os.path.isdir(out_dir) else set()
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", out_dir, ROOT],
                   check=True)
    new = sorted(f for f in os.listdir(out_dir) if f.endswith(".whl") and f.startswith("vitrail-") and f not in before)
    if not new:
        new = sorted(f for f in os.listdir(out_dir) if f.startswith("vitrail-") and f.endswith(".whl"))
    return os.path.join(out_dir, new[-1])


def manifest_with_wheel(text: str, wheel_name: str) -> str:
    line = f'wheels = ["./wheels/{wheel_name}"]'
    if re.search(r"^wheels\s*=.*$", text, re.M):
        return re.sub(r"^wheels\s*=.*$", line, text, count=1, flags=re.M)
    return text.rstrip("\n") + "\n" + line + "\n"


def build_extension(wheel: str, out: str) -> str:
    """Zips blender_addon/ (manifest at the root) with ``wheel`` under wheels/; returns the zip path."""
    with open(os.path.join(ADDON, "blender_manifest.toml"), encoding="utf-8") as f:
        manifest = manifest_with_wheel(f.read(), os.path.basename(wheel))
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with zipfile.ZipFile(out + ".tmp", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("blender_manifest.toml", manifest)
        for dirpath, dirnames, filenames in os.walk(ADDON):
            dirnames[:] = sorted(d for d in dirnames if d not in EXCLUDE_DIRS)
            for fn in sorted(filenames):
                if fn == "blender_manifest.toml" or fn.endswith((".pyc", ".pyo")):
                    continue
                full = os.path.join(dirpath, fn)
                z.write(full, os.path.relpath(full, ADDON).replace(os.sep, "/"))
        z.write(wheel, f"wheels/{os.path.basename(wheel)}")
    os.replace(out + ".tmp", out)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build-dir", default=os.environ.get("VITRAIL_BUILD_DIR", os.path.join(ROOT, "build")),
                   help="built tree holding python/vitrail (default: build/ or $VITRAIL_BUILD_DIR)")
    p.add_argument("--pip", action="store_true", help="build the wheel with pip wheel (pyproject.toml) instead")
    p.add_argument("--wheel", help="bundle this existing wheel")
    p.add_argument("--out", help="the extension zip (default: dist/vitrail-blender-<version>.zip)")
    args = p.parse_args(argv)
    out = args.out or os.path.join(ROOT, "dist", f"vitrail-blender-{project_version()}.zip")
    with tempfile.TemporaryDirectory() as tmp:
        if args.wheel:
            wheel = args.wheel
        elif args.pip:
            wheel = wheel_by_pip(os.path.join(ROOT, "dist"))
        else:
            wheel = wheel_from_build(os.path.abspath(args.build_dir), tmp)
        path = build_extension(wheel, out)
    print(f"wrote {path} (wheel {os.path.basename(wheel)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
