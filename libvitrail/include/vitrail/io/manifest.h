// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Capture manifests: the image files of an acquisition, as a small TOML or JSON file.
///
/// A manifest lists the observation/illumination pairs of a capture — each side one image file
/// or an exposure bracket of files with their exposures — with the geometry (camera and light
/// sizes, window, an optional camera-to-light map or the calibration frames it is measured from),
/// the working colour space and each entry's colour space.
/// The schema, with a full example, is `docs/capture_manifest.md`. TOML (`.toml`) and JSON
/// (`.json`, or any file starting with `{`) hold the same structure.
///
/// Rules:
///  - Relative paths resolve against the manifest's folder; a loaded manifest holds absolute,
///    normalised paths, and `saveManifest` writes them relative to the destination's folder.
///  - Loading checks the structure (types, unknown keys, counts of bracket files and exposures,
///    colour space names against the OCIO config) and, with `checkFiles`, every file's header
///    (existence, size against the geometry, channels, exposure data). Problems are reported
///    all at once: FormatError whose message names the manifest, the entry (`pairs[3].
///    observation.bracket[1]`), the file and the problem, one per line.
///  - A pair may be skipped (`skip = "sun directly behind the window"`): it stays in the
///    manifest, is listed by tools, and is left out of the stacks.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "vitrail/io/hdr_merge.h"
#include "vitrail/model/geometry.h"

namespace vitrail {

class ColorConfig;

/// Which side of the pairs a stack holds.
enum class ManifestSide { Observations, Illuminations };
/// "observations", "illuminations".
const char* manifestSideName(ManifestSide side);
/// The side named `name`. \throw InvalidArgument naming the two sides.
ManifestSide manifestSideFromName(const std::string& name);

/// One image file of a manifest entry and its exposure (both unset: exposure 1 for a single
/// file; a bracket file without either takes the file's EXIF ExposureTime).
struct ManifestFile {
  std::string path;               ///< absolute once loaded
  std::optional<double> exposure;  ///< exposure time in seconds
  std::optional<double> ev;        ///< or exposure value in stops, relative: factor 2^ev
};

/// One side of a pair: a file, or an exposure bracket of files merged into one linear frame.
struct ManifestImage {
  std::vector<ManifestFile> files;
  bool bracket = false;
  /// Colour space of the stored values (an OCIO name); "" = the manifest default for the side,
  /// else the config's file rules (EXR/HDR scene-linear, PNG/JPEG sRGB, ...).
  std::string colorSpace;
};

/// An observation and the illumination it was taken under.
struct ManifestPair {
  int index = 0;  ///< position in the manifest's list, from 0
  ManifestImage observation;
  ManifestImage illumination;
  std::string skip;  ///< non-empty: the pair is left out, with this reason
};

/// Geometry of the capture; zero sizes mean "from the first pair's files" until loaded. At most
/// one camera-to-light map is given: an affine map, a homography, or a map file; none is the
/// default scaling, unless the manifest names calibration frames (then the calibration's result).
struct ManifestGeometry {
  Size2 camera;
  Size2 light;
  int window = 9;
  std::optional<Affine2> affine;
  /// Row-major 3x3: u = (h0 x + h1 y + h2) / (h6 x + h7 y + h8), v likewise with h3..h5.
  std::optional<Homography2> homography;
  /// An image (EXR) whose first two channels are the light (u, v) of every camera pixel centre,
  /// NaN where a pixel sees no light plane: the `map.exr` that `vitrail calibrate` writes.
  std::string map;
  /// Non-empty: the manifest names calibration frames whose result (this folder's
  /// calibration.json) does not exist yet, so there is no geometry until `vitrail calibrate`.
  std::string pendingCalibration;
  /// \throw InvalidArgument if a size is not set, the window is not a positive odd number or
  ///        calibration is pending; IoError / FormatError for a map file that cannot be read or
  ///        does not match the camera.
  BandGeometry toBandGeometry() const;
};

/// The structured-light frames a capture was calibrated from (`vitrail.calibration_patterns`),
/// in the order `vitrail.calibration_frame_names` gives.
struct ManifestCalibration {
  std::vector<ManifestImage> frames;
  int period = 0;      ///< the patterns' period in light pixels; 0 = the default
  std::string output;  ///< folder the result goes to (default: `calibration` beside the manifest)
  bool empty() const { return frames.empty(); }
};

/// A capture manifest, loaded.
struct CaptureManifest {
  std::string path;    ///< the file it was loaded from ("" if built in memory)
  std::string folder;  ///< relative paths resolve against this
  std::string workingSpace = "Linear Rec.709";
  std::string observationColorSpace;   ///< default colour space of observations ("" = file rules)
  std::string illuminationColorSpace;  ///< default colour space of illuminations ("" = file rules)
  ManifestGeometry geometry;
  ManifestCalibration calibration;
  HdrMergeOptions hdr;
  std::vector<ManifestPair> pairs;

  /// Number of pairs not skipped.
  int usedPairs() const;
};

/// Reads and validates the manifest at `path` (see the file comment). Geometry sizes left out
/// are taken from the first used pair's files. `checkFiles` also reads every file's header.
/// \throw IoError if the file cannot be read; FormatError listing every problem found.
CaptureManifest loadManifest(const std::string& path, const ColorConfig& config, bool checkFiles = true);

/// Every problem found in `manifest` reading the headers of all its files (the checks of
/// `loadManifest`'s `checkFiles`), one message each; empty if it is usable.
std::vector<std::string> checkManifest(const CaptureManifest& manifest, const ColorConfig& config);

/// Writes `manifest` as TOML (`.toml`) or JSON (`.json`), atomically, paths relative to the
/// destination's folder. \throw IoError; InvalidArgument for another extension.
void saveManifest(const CaptureManifest& manifest, const std::string& path);

/// How `manifestForFolder` finds the files.
struct ManifestFolderOptions {
  std::string observations = "obs_*";     ///< glob pattern, relative to the folder ('/' matches folders)
  std::string illuminations = "light_*";  ///< glob pattern of the illuminations
  std::string workingSpace;               ///< "" = the config's scene_linear
  std::string observationColorSpace;      ///< "" = file rules
  std::string illuminationColorSpace;     ///< "" = file rules
  int window = 9;
  /// > 1: consecutive observation files (in natural order) form brackets of this many
  /// exposures, the exposures taken from `bracketEv` (stops) or else from each file's EXIF.
  int bracket = 0;
  std::vector<double> bracketEv;
};

/// A manifest for the images of `folder` matching the patterns, paired in natural order
/// (obs_2 before obs_10); sizes from the first files' headers. Not saved: see `saveManifest`.
/// \throw InvalidArgument if nothing matches or the counts differ (naming both patterns and
///        counts); IoError for an unreadable folder or file.
CaptureManifest manifestForFolder(const std::string& folder, const ManifestFolderOptions& options,
                                  const ColorConfig& config);

namespace detail {
/// One frame of a side with everything its files' headers settle (internal: shared by
/// checkManifest and FileStackSource).
struct ResolvedFrame {
  int pair = 0;
  std::vector<std::string> files;
  std::vector<double> exposures;  ///< relative exposure of each file (1 when none is given)
  bool bracket = false;
  std::string colorSpace;         ///< the stored values' colour space, resolved
  int channels = 0;               ///< 3 (RGB) or 1 (grey)
};
/// Resolves the used pairs' `side`, reading every file's header; appends one message per
/// problem (size, channels, exposure, unreadable file) to `problems`.
std::vector<ResolvedFrame> resolveSide(const CaptureManifest& manifest, ManifestSide side, const ColorConfig& config,
                                       std::vector<std::string>& problems);
}  // namespace detail

}  // namespace vitrail
