// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Geometry of a banded light transport matrix: which light pixels each camera pixel sees.
///
/// Conventions (docs/conventions.md, "Geometry"): camera pixel (x, y) — column x, row y, row 0
/// at the top — has its centre at (x + ½, y + ½). By default it maps to the light plane at
/// \f$ u = (x + ½) W_l / W_c,\ v = (y + ½) H_l / H_c \f$; an affine map, a homography (a camera
/// in perspective) or a dense measured map (lens distortion, refraction: `vitrail.calibrate`) may
/// replace this. A pixel *sees no light plane* when the dense map holds NaN there or the
/// homography sends it behind the horizon; its window lies wholly off the plane (its row of T
/// is zero) and `seesLight` is false.
/// Its window \f$ W_n \f$ is the `w × w` block of light pixels centred on the *anchor*
/// \f$ (\lfloor u \rfloor, \lfloor v \rfloor) \f$; w is odd and \f$ \nu = w^2 \f$. Window cell
/// (i, j) — row i, column j, both in [0, w) — is light pixel
/// \f$ (a_x - h + j,\ a_y - h + i) \f$ with \f$ h = (w-1)/2 \f$. Cells outside the light plane
/// are structural zeros of T.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "vitrail/model/image.h"

namespace vitrail {

/// An affine map from camera coordinates (x, y) to light coordinates (u, v):
/// `u = m[0] x + m[1] y + m[2]`, `v = m[3] x + m[4] y + m[5]`.
struct Affine2 {
  std::array<double, 6> m{1, 0, 0, 0, 1, 0};
  friend bool operator==(const Affine2& a, const Affine2& b) { return a.m == b.m; }
};

/// A projective map from camera to light coordinates: with \f$ (u', v', w')^T = H (x, y, 1)^T \f$
/// (row-major `m`), \f$ u = u'/w',\ v = v'/w' \f$. Points with \f$ w' \le 0 \f$ lie behind the
/// horizon and see no light plane. BandGeometry scales `m` so that \f$ w' > 0 \f$ at the camera's centre.
struct Homography2 {
  std::array<double, 9> m{1, 0, 0, 0, 1, 0, 0, 0, 1};
  friend bool operator==(const Homography2& a, const Homography2& b) { return a.m == b.m; }
};

/// Measured light positions of camera pixel centres: `uv[2 (y W + x) + {0, 1}]` is (u, v) of camera
/// pixel (x, y) — the layout of a numpy `(H, W, 2)` float32 array. NaN marks a pixel that sees no
/// light plane.
struct DenseMap {
  Size2 size;
  std::vector<float> uv;
};

/// Integer offset (of a crop in the frame its map was given in).
struct Offset2 {
  int x = 0;
  int y = 0;
  friend bool operator==(const Offset2& a, const Offset2& b) { return a.x == b.x && a.y == b.y; }
};

/// The kind of camera-to-light map a BandGeometry holds.
enum class MapKind { Scaling, Affine, Homography, Dense };
/// "scaling", "affine", "homography" or "dense".
const char* mapKindName(MapKind k);

/// Integer light-plane coordinates of a window's centre cell.
struct Anchor {
  int x = 0;
  int y = 0;
  friend bool operator==(const Anchor& a, const Anchor& b) { return a.x == b.x && a.y == b.y; }
  friend bool operator!=(const Anchor& a, const Anchor& b) { return !(a == b); }
};

/// \brief Camera and light sizes, window width and camera-to-light mapping of a banded LTM.
///
/// Immutable once built; cheap to copy.
class BandGeometry {
 public:
  BandGeometry() = default;
  /// \throw InvalidArgument if a size is not positive or `window` is not a positive odd number.
  BandGeometry(Size2 camera, Size2 light, int window);
  /// Same, with an explicit affine camera-to-light map replacing the default scaling.
  BandGeometry(Size2 camera, Size2 light, int window, const Affine2& cameraToLight);
  /// Same, with a homography. \throw InvalidArgument if a coefficient is not finite or the map
  /// is singular.
  BandGeometry(Size2 camera, Size2 light, int window, const Homography2& cameraToLight);
  /// Restores a crop of a homography geometry: `cameraToLight` exactly as the parent keeps it
  /// (its sign already fixed there, so not re-decided at the crop's centre, which may be blind)
  /// and the crop's offsets. How LTM files and pickles bring back tiles and regions.
  BandGeometry(Size2 camera, Size2 light, int window, const Homography2& cameraToLight, Offset2 cameraOffset,
               Offset2 lightOffset);
  /// Same, with a dense map of `camera` size (shared, never copied by copies of the geometry).
  /// \throw InvalidArgument if its size differs from `camera`, a value is infinite, or an entry
  /// has one coordinate NaN and not the other.
  BandGeometry(Size2 camera, Size2 light, int window, std::shared_ptr<const DenseMap> cameraToLight);

  Size2 camera() const { return camera_; }
  Size2 light() const { return light_; }
  int window() const { return window_; }
  int halfWindow() const { return window_ / 2; }
  /// \f$ \nu = w^2 \f$, the number of cells in a window.
  int nu() const { return window_ * window_; }
  std::int64_t cameraPixels() const { return camera_.area(); }
  std::int64_t lightPixels() const { return light_.area(); }

  MapKind mapKind() const { return kind_; }
  /// Whether an explicit affine map was given (otherwise the default scaling, a homography or a
  /// dense map applies).
  bool hasAffine() const { return kind_ == MapKind::Affine; }
  /// Whether the map is the default scaling or affine (`mapping()` exists).
  bool isAffine() const { return kind_ == MapKind::Scaling || kind_ == MapKind::Affine; }
  /// The affine camera-to-light map in effect (the default scaling when none was given).
  /// \throw InvalidArgument for a homography or a dense map (see `homography`, `denseMap`).
  Affine2 mapping() const;
  /// The homography (an affine map embedded when isAffine()), in the map's own frame (see
  /// cameraOffset, lightOffset). \throw InvalidArgument for a dense map.
  Homography2 homography() const;
  /// The dense map (camera-sized), or null.
  const std::shared_ptr<const DenseMap>& denseMap() const { return dense_; }
  /// Where this geometry's camera pixel (0, 0) lies in the frame its homography was given in
  /// (non-zero only for crops and tiles of homography geometries; crops of a dense map slice it).
  Offset2 cameraOffset() const { return cameraOffset_; }
  /// Where this geometry's light pixel (0, 0) lies in the frame its homography or dense map gives
  /// positions in (non-zero only for crops and tiles of those). Integer offsets keep crops exact.
  Offset2 lightOffset() const { return lightOffset_; }
  /// Whether `other` relates the same camera and light pixels in the same way (sizes and map;
  /// the window may differ).
  bool sameMap(const BandGeometry& other) const;

  /// Light-plane position (u, v) of the centre of camera pixel (x, y); NaN when it sees no light
  /// plane.
  std::array<double, 2> lightPosition(int x, int y) const;
  /// Whether camera pixel (x, y) sees the light plane at all (see the file comment); always true
  /// for affine maps.
  bool seesLight(int x, int y) const;
  /// The number of camera pixels that see no light plane.
  std::int64_t blindPixels() const;
  /// The anchor (centre cell) of camera pixel (x, y)'s window. Exact integer arithmetic for
  /// the default map; for a pixel that sees no light plane, `kBlindAnchor` (every cell outside).
  /// \throw OutOfRange if (x, y) is outside the camera.
  Anchor anchor(int x, int y) const;
  /// The anchors of camera pixels (x0 … x0 + n − 1, y), equal to `anchor`'s: for the default map
  /// stepped exactly without a division per pixel (what the relighters' inner loops call).
  /// \throw OutOfRange if the run leaves the camera.
  void anchorRow(int y, int x0, int n, Anchor* out) const;
  /// The anchor of pixels that see no light plane: far enough off the plane that no window reaches it.
  static constexpr int kBlindAnchor = -(1 << 28);
  /// Light pixel (column, row) of window cell (i, j) around `a`.
  std::array<int, 2> cell(Anchor a, int i, int j) const {
    return {a.x - halfWindow() + j, a.y - halfWindow() + i};
  }
  /// Whether window cell (i, j) around `a` lies on the light plane (else a structural zero).
  bool cellInside(Anchor a, int i, int j) const {
    const int u = a.x - halfWindow() + j, v = a.y - halfWindow() + i;
    return u >= 0 && v >= 0 && u < light_.width && v < light_.height;
  }
  /// Flat light index (row-major) of window cell (i, j) around `a`, or -1 if outside.
  std::int64_t lightIndex(Anchor a, int i, int j) const {
    const int u = a.x - halfWindow() + j, v = a.y - halfWindow() + i;
    if (u < 0 || v < 0 || u >= light_.width || v >= light_.height) return -1;
    return std::int64_t(v) * light_.width + u;
  }

  /// A copy with another window width (same sizes and map).
  BandGeometry withWindow(int window) const;
  /// The geometry of camera pixels [x0, x0 + camera.width) × [y0, y0 + camera.height) against
  /// light pixels from (lightX0, lightY0) on, of size `light`: anchors are exactly the original's
  /// minus (lightX0, lightY0). For homography and dense maps (affine maps are cropped by
  /// refitting their offset: see cropGeometry). \throw OutOfRange if the camera region leaves
  /// the camera; InvalidArgument for affine maps.
  BandGeometry cropped(int x0, int y0, Size2 camera, int lightX0, int lightY0, Size2 light) const;

  /// A copy with these offsets into its map's frame (stored crops of homography and dense
  /// geometries carry them). \throw InvalidArgument for affine maps, or a camera offset with a
  /// dense map (those are sliced).
  BandGeometry withOffsets(Offset2 camera, Offset2 light) const;

  /// One-line description, e.g. `BandGeometry(camera=128x128, light=64x64, window=9)`.
  std::string describe() const;

  friend bool operator==(const BandGeometry& a, const BandGeometry& b);
  friend bool operator!=(const BandGeometry& a, const BandGeometry& b) { return !(a == b); }

 private:
  Size2 camera_{}, light_{};
  int window_ = 1;
  MapKind kind_ = MapKind::Scaling;
  Affine2 affine_;            // Affine
  Homography2 homography_;    // Homography
  std::shared_ptr<const DenseMap> dense_;  // Dense
  Offset2 cameraOffset_, lightOffset_;
};

}  // namespace vitrail
