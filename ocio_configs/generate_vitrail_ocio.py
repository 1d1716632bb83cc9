#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Writes ``vitrail.ocio``, VITRAIL's OpenColorIO config, from first principles.

Every matrix is derived here in exact rational arithmetic from the published primaries and
white points (ITU-R BT.709, BT.2020, SMPTE EG 432-1 / Display P3, Adobe RGB (1998), ROMM RGB,
SMPTE ST 2065-1 AP0, S-2014-004 AP1), with the Bradford transform for spaces whose white is not
D65, and printed to 15 significant digits. The reference space is CIE XYZ with a D65 white
(Y of white = 1). Nothing else goes into the file, so regenerating is the way to change it:

    python3 ocio_configs/generate_vitrail_ocio.py -o ocio_configs/vitrail.ocio

A test (tests/python/test_color.py) checks that the committed file is what this script writes.
Standard library only (no numpy), so it runs anywhere.
"""
from __future__ import annotations

import argparse
import sys
from fractions import Fraction as F

# --- colorimetry ---------------------------------------------------------------------------

Matrix = list  # 3x3 list of Fractions


def xy_to_XYZ(x: str, y: str) -> list:
    """Tristimulus values of chromaticity (x, y) with Y = 1."""
    x, y = F(x), F(y)
    return [x / y, F(1), (1 - x - y) / y]


def inv3(m: Matrix) -> Matrix:
    (a, b, c), (d, e, f), (g, h, i) = m
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return [[(e * i - f * h) / det, (c * h - b * i) / det, (b * f - c * e) / det],
            [(f * g - d * i) / det, (a * i - c * g) / det, (c * d - a * f) / det],
            [(d * h - e * g) / det, (b * g - a * h) / det, (a * e - b * d) / det]]


def mul(a: Matrix, b: Matrix) -> Matrix:
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def mulv(a: Matrix, v: list) -> list:
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def rgb_to_xyz(red, green, blue, white) -> Matrix:
    """RGB -> XYZ of a space given by its primaries' and white's (x, y): RGB (1,1,1) -> white."""
    prim = [list(col) for col in zip(xy_to_XYZ(*red), xy_to_XYZ(*green), xy_to_XYZ(*blue))]
    scale = mulv(inv3(prim), xy_to_XYZ(*white))
    return [[prim[i][j] * scale[j] for j in range(3)] for i in range(3)]


# Bradford cone response (Lam 1985), as in ICC.1 Annex E and the ACES documents.
BRADFORD = [[F("0.8951"), F("0.2664"), F("-0.1614")],
            [F("-0.7502"), F("1.7135"), F("0.0367")],
            [F("0.0389"), F("-0.0685"), F("1.0296")]]


def bradford(src_white, dst_white) -> Matrix:
    """von Kries adaptation in the Bradford cone space: XYZ under src_white -> under dst_white."""
    s, d = mulv(BRADFORD, xy_to_XYZ(*src_white)), mulv(BRADFORD, xy_to_XYZ(*dst_white))
    gain = [[d[i] / s[i] if i == j else F(0) for j in range(3)] for i in range(3)]
    return mul(inv3(BRADFORD), mul(gain, BRADFORD))


D65 = ("0.3127", "0.3290")      # ITU-R BT.709 / IEC 61966-2-1
D50 = ("0.3457", "0.3585")      # ISO 22028-2 (ROMM RGB)
ACES_WHITE = ("0.32168", "0.33767")  # SMPTE ST 2065-1 ("D60")

PRIMARIES = {
    "rec709": (("0.64", "0.33"), ("0.30", "0.60"), ("0.15", "0.06"), D65),
    "rec2020": (("0.708", "0.292"), ("0.170", "0.797"), ("0.131", "0.046"), D65),
    "p3d65": (("0.680", "0.320"), ("0.265", "0.690"), ("0.150", "0.060"), D65),
    "adobergb": (("0.64", "0.33"), ("0.21", "0.71"), ("0.15", "0.06"), D65),
    "prophoto": (("0.7347", "0.2653"), ("0.1596", "0.8404"), ("0.0366", "0.0001"), D50),
    "ap0": (("0.7347", "0.2653"), ("0.0", "1.0"), ("0.0001", "-0.0770"), ACES_WHITE),
    "ap1": (("0.713", "0.293"), ("0.165", "0.830"), ("0.128", "0.044"), ACES_WHITE),
}


def to_xyz_d65(space: str) -> Matrix:
    """RGB of `space` -> CIE XYZ D65, Bradford-adapted where the space's white is not D65."""
    red, green, blue, white = PRIMARIES[space]
    m = rgb_to_xyz(red, green, blue, white)
    return m if white == D65 else mul(bradford(white, D65), m)


# --- YAML writing --------------------------------------------------------------------------

def num(v: F) -> str:
    s = f"{float(v):.15g}"
    return "0" if s == "-0" else s


def matrix(m: Matrix, direction: str = "") -> str:
    rows = [", ".join(num(v) for v in row) + ", 0" for row in m]
    body = (",\n" + " " * 20).join(rows + ["0, 0, 0, 1"])
    extra = f", direction: {direction}" if direction else ""
    return f"!<MatrixTransform> {{matrix: [{body}]{extra}}}"


# The IEC 61966-2-1 curve as OCIO (and Blender, and the ACES configs) write it: forward decodes.
SRGB_CURVE = "!<ExponentWithLinearTransform> {gamma: 2.4, offset: 0.055}"
SRGB_CURVE_INV = "!<ExponentWithLinearTransform> {gamma: 2.4, offset: 0.055, direction: inverse}"
# ACEScct (S-2016-001): lin -> (log2(lin) + 9.72) / 17.52 above 2^-7, a C1 line below; forward
# encodes. OCIO derives the line's slope (10.5402377416545) and offset (0.0729055341958355)
# from continuity of value and slope at the break, exactly as the specification does.
ACESCCT_CURVE = ("!<LogCameraTransform> {base: 2, log_side_slope: " + num(F(1) / F("17.52")) +
                 ", log_side_offset: " + num(F("9.72") / F("17.52")) +
                 ", lin_side_break: 0.0078125, direction: inverse}")


def group(*children: str) -> str:
    inner = "\n".join(f"        - {c}" for c in children)
    return f"!<GroupTransform>\n      children:\n{inner}"


def colorspace(name, family, encoding, description, *, aliases=(), to_ref=None, from_ref=None,
               isdata=False) -> str:
    lines = ["  - !<ColorSpace>", f"    name: {name}"]
    if aliases:
        lines.append("    aliases: [" + ", ".join(aliases) + "]")
    lines += [f"    family: {family}", "    equalitygroup: \"\"", "    bitdepth: 32f",
              "    description: |"]
    lines += [f"      {line}" for line in description.strip().splitlines()]
    lines += [f"    isdata: {'true' if isdata else 'false'}", f"    encoding: {encoding}"]
    if to_ref:
        lines.append(f"    to_scene_reference: {to_ref}")
    if from_ref:
        lines.append(f"    from_scene_reference: {from_ref}")
    return "\n".join(lines)


def build() -> str:
    m709, m2020, mp3 = to_xyz_d65("rec709"), to_xyz_d65("rec2020"), to_xyz_d65("p3d65")
    madobe, mpro = to_xyz_d65("adobergb"), to_xyz_d65("prophoto")
    map0, map1 = to_xyz_d65("ap0"), to_xyz_d65("ap1")

    spaces = [
        colorspace("Linear CIE-XYZ D65", "Linear", "scene-linear", """
CIE 1931 XYZ tristimulus values, white D65 (x 0.3127, y 0.3290) at Y = 1: the reference
(interchange) space of this config. Every other space is defined by its transform to it.""",
                   aliases=("XYZ", "lin_ciexyz_d65", "Linear CIE-XYZ")),
        colorspace("Linear Rec.709", "Linear", "scene-linear", """
Scene-linear ITU-R BT.709 / sRGB primaries, D65 white: the default working space (scene_linear),
as in Blender. RGB (1,1,1) is D65 white with luminance Y = 1.""",
                   aliases=("Linear", "Linear BT.709", "lin_rec709", "lin_srgb",
                            "Utility - Linear - sRGB", "Utility - Linear - Rec.709"),
                   to_ref=matrix(m709)),
        colorspace("Linear Rec.709 (camera raw, D65)", "Camera", "scene-linear", """
A camera raw file developed to linear Rec.709 primaries, white-balanced to D65, no tone curve
(LibRaw/dcraw -4 -o 1, rawpy output_color=sRGB with gamma=(1, 1), darktable/RawTherapee linear
export). Numerically the same as Linear Rec.709; a separate name so that captures say how they
were made.""",
                   to_ref=matrix(m709)),
        colorspace("Linear Rec.2020", "Linear", "scene-linear", """
Scene-linear ITU-R BT.2020 primaries, D65 white (a working-space choice in Blender 5).""",
                   aliases=("Linear BT.2020", "lin_rec2020", "Utility - Linear - Rec.2020"),
                   to_ref=matrix(m2020)),
        colorspace("Linear DCI-P3 D65", "Linear", "scene-linear", """
Scene-linear P3 primaries (SMPTE EG 432-1) with a D65 white, as Blender names it.""",
                   aliases=("Linear P3-D65", "lin_p3d65", "Utility - Linear - P3-D65"),
                   to_ref=matrix(mp3)),
        colorspace("Linear ProPhoto RGB", "Linear", "scene-linear", """
Scene-linear ROMM RGB (ISO 22028-2) primaries, D50 white, Bradford-adapted to D65: the linear
ProPhoto export of raw developers (Lightroom, darktable, RawTherapee).""",
                   aliases=("Linear ROMM RGB", "lin_prophoto"),
                   to_ref=matrix(mpro)),
        colorspace("ACEScg", "ACES", "scene-linear", """
ACES AP1 primaries (S-2014-004), ACES white (x 0.32168, y 0.33767) Bradford-adapted to D65:
the ACES CG working space. Chromatic adaptation maps white to white, so RGB (1,1,1) here is
RGB (1,1,1) in every other RGB space of this config.""",
                   aliases=("ACES - ACEScg", "lin_ap1"),
                   to_ref=matrix(map1)),
        colorspace("ACES2065-1", "ACES", "scene-linear", """
ACES AP0 primaries (SMPTE ST 2065-1), ACES white Bradford-adapted to D65: the ACES
archival/interchange space (aces_interchange).""",
                   aliases=("ACES - ACES2065-1", "lin_ap0"),
                   to_ref=matrix(map0)),
        colorspace("ACEScct", "Log", "log", """
ACEScct (S-2016-001): ACEScg encoded by log2 above linear 2^-7 = 0.0078125 and by a continuous
line below (10.5402377416545 x + 0.0729055341958355); linear 0.18 encodes to 0.4135884.
Used for grading and log compositing (compositing_log, color_timing).""",
                   aliases=("ACES - ACEScct", "acescct_ap1"),
                   to_ref=group(ACESCCT_CURVE, matrix(map1))),
        colorspace("sRGB", "Display", "sdr-video", """
sRGB (IEC 61966-2-1): Rec.709 primaries, D65 white, the piecewise sRGB curve, as a texture
(8-bit image) and display encoding, as in Blender. The curve is OCIO's ExponentWithLinear
gamma 2.4 offset 0.055, whose linear toe is the C1-continuous one (slope 12.9232 below linear
0.0030399): it equals the IEC formula from linear 0.0031308 up and differs from it by at most
1e-5 (0.0025 of an 8-bit code) below.""",
                   aliases=("sRGB - Texture", "srgb_tx", "Utility - sRGB - Texture",
                            "sRGB Encoded Rec.709 (sRGB)"),
                   to_ref=group(SRGB_CURVE, matrix(m709))),
        colorspace("Display P3", "Display", "sdr-video", """
Display P3 (Apple): P3 primaries, D65 white, the sRGB piecewise curve. Phones and recent
cameras write their JPEG/HEIF images in it.""",
                   aliases=("sRGB Encoded P3-D65", "srgb_encoded_p3d65"),
                   to_ref=group(SRGB_CURVE, matrix(mp3))),
        colorspace("Adobe RGB (1998)", "Display", "sdr-video", """
Adobe RGB (1998): its primaries, D65 white, a pure power 563/256 = 2.19921875 (negative values
mirrored). The wide-gamut JPEG/TIFF option of many cameras.""",
                   aliases=("Adobe RGB", "adobe_rgb_1998"),
                   to_ref=group("!<ExponentTransform> {value: 2.19921875, style: mirror}",
                                matrix(madobe))),
        colorspace("Rec.1886", "Display", "sdr-video", """
ITU-R BT.1886 with a zero black level: Rec.709 primaries, D65 white, pure power 2.4 (negative
values mirrored), as Blender's Rec.1886.""",
                   aliases=("Rec.1886 Rec.709",),
                   to_ref=group("!<ExponentTransform> {value: 2.4, style: mirror}", matrix(m709))),
        colorspace("ACES 1.0 SDR-video (sRGB)", "View", "sdr-video", """
Preview image formation: the ACES 1.0 SDR video output transform (RRT + ODT, OCIO built-in
"ACES-OUTPUT - ACES2065-1_to_CIE-XYZ-D65 - SDR-VIDEO_1.0") shown on an sRGB display. Tone-maps
scene-linear values above 1 (skies, sun) into [0, 1]; the "ACES 1.0 SDR-video" view.""",
                   from_ref=group(matrix(map0, "inverse"),
                                  "!<BuiltinTransform> {style: \"ACES-OUTPUT - ACES2065-1_to_CIE-XYZ-D65 - SDR-VIDEO_1.0\"}",
                                  "!<BuiltinTransform> {style: \"DISPLAY - CIE-XYZ-D65_to_sRGB\"}")),
        colorspace("ACES 1.0 SDR-video (Display P3)", "View", "sdr-video", """
Preview image formation: the ACES 1.0 SDR video output transform (as for the sRGB display)
shown on a Display P3 display; the "ACES 1.0 SDR-video" view of that display.""",
                   from_ref=group(matrix(map0, "inverse"),
                                  "!<BuiltinTransform> {style: \"ACES-OUTPUT - ACES2065-1_to_CIE-XYZ-D65 - SDR-VIDEO_1.0\"}",
                                  matrix(mp3, "inverse"), SRGB_CURVE_INV)),
    ]
    cameras = [
        ("ARRI LogC3 (EI800)", "ARRI_ALEXA-LOGC-EI800-AWG_to_ACES2065-1",
         "ARRI ALEXA LogC v3 at EI 800, ALEXA Wide Gamut 3."),
        ("S-Log3 S-Gamut3.Cine", "SONY_SLOG3-SGAMUT3.CINE_to_ACES2065-1", "Sony S-Log3, S-Gamut3.Cine."),
        ("S-Log3 S-Gamut3", "SONY_SLOG3-SGAMUT3_to_ACES2065-1", "Sony S-Log3, S-Gamut3."),
        ("CanonLog3 CinemaGamut D55", "CANON_CLOG3-CGAMUT_to_ACES2065-1",
         "Canon Log 3, Cinema Gamut, daylight (D55) IDT."),
        ("V-Log V-Gamut", "PANASONIC_VLOG-VGAMUT_to_ACES2065-1", "Panasonic V-Log, V-Gamut."),
        ("Log3G10 REDWideGamutRGB", "RED_LOG3G10-RWG_to_ACES2065-1", "RED Log3G10, REDWideGamutRGB."),
    ]
    for name, style, what in cameras:
        spaces.append(colorspace(name, "Camera", "log", f"""
{what} Camera-side input for log video captures: the vendor's IDT as OCIO's
built-in "{style}", then ACES2065-1 to the reference.""",
                                 to_ref=group(f"!<BuiltinTransform> {{style: \"{style}\"}}", matrix(map0))))
    spaces.append(colorspace("Non-Color", "Data", "data", """
Data, not colour: normals, masks, transmittance codes, calibration patterns. Never converted
(isdata): any conversion from or to it is the identity.""",
                             aliases=("Raw", "Generic Data", "Utility - Raw"), isdata=True))

    views = """
    - !<View> {name: Standard, colorspace: %s}
    - !<View> {name: ACES 1.0 SDR-video, colorspace: %s}
    - !<View> {name: Raw, colorspace: Non-Color}"""

    return f"""\
# SPDX-License-Identifier: Apache-2.0
# VITRAIL's OpenColorIO config: the colour spaces of stained-glass captures, relighting and
# previews, named as Blender names them where Blender has the space.
#
# Generated by ocio_configs/generate_vitrail_ocio.py (exact rational arithmetic from published
# primaries and white points, Bradford adaptation for non-D65 whites); edit that script and
# regenerate, not this file. Profile 2.1 with OCIO 2.1 features only, so that Debian's
# OCIO 2.1 (which VITRAIL links) and Blender's OCIO 2.4 both read it; Blender's own config is
# profile 2.4, which OCIO 2.1 cannot read. Checked with `ociocheck --iconfig vitrail.ocio`.
# No LUT files: every transform is analytic.
#
# Reference space: Linear CIE-XYZ D65 (cie_xyz_d65_interchange). Working space: Linear Rec.709
# (scene_linear), as in Blender.

ocio_profile_version: 2.1

environment:
  {{}}
search_path: ""
strictparsing: true
name: vitrail
description: VITRAIL colour management (scene-linear Rec.709 working space, CIE XYZ D65 reference)

roles:
  aces_interchange: ACES2065-1
  cie_xyz_d65_interchange: Linear CIE-XYZ D65
  color_picking: sRGB
  color_timing: ACEScct
  compositing_log: ACEScct
  data: Non-Color
  default: Linear Rec.709
  default_byte: sRGB
  default_float: Linear Rec.709
  default_sequencer: sRGB
  matte_paint: Linear Rec.709
  reference: Linear CIE-XYZ D65
  rendering: Linear Rec.709
  scene_linear: Linear Rec.709
  texture_paint: Linear Rec.709

file_rules:
  - !<Rule> {{name: OpenEXR, colorspace: scene_linear, pattern: "*", extension: "[eE][xX][rR]"}}
  - !<Rule> {{name: Radiance HDR, colorspace: scene_linear, pattern: "*", extension: "[hH][dD][rR]"}}
  - !<Rule> {{name: PNG, colorspace: sRGB, pattern: "*", extension: "[pP][nN][gG]"}}
  - !<Rule> {{name: JPEG, colorspace: sRGB, pattern: "*", extension: "[jJ][pP][gG]"}}
  - !<Rule> {{name: JPEG (long), colorspace: sRGB, pattern: "*", extension: "[jJ][pP][eE][gG]"}}
  - !<Rule> {{name: Default, colorspace: default}}

displays:
  sRGB:{views % ("sRGB", "ACES 1.0 SDR-video (sRGB)")}
  Display P3:{views % ("Display P3", "ACES 1.0 SDR-video (Display P3)")}

active_displays: [sRGB, Display P3]
active_views: [Standard, ACES 1.0 SDR-video, Raw]

colorspaces:
""" + "\n\n".join(spaces) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", help="file to write (default: stdout)")
    args = ap.parse_args(argv)
    text = build()
    if args.output:
        with open(args.output, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
