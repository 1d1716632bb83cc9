// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Level-of-detail pyramid of an LTM: coarser windows for windows seen from afar.
///
/// Level k + 1 pools level k by 2 × 2 on both sides of T, which keeps it banded:
///  - camera side: a coarse pixel X is the mean of the (up to 4) fine pixels of its 2 × 2 block,
///    so the coarse render is the box-filtered (2 × 2 mean) fine render;
///  - light side: coarse light cell m' is the 2 × 2 block of fine light cells {m}, and
///    \f$ T'[X, m'] = \operatorname{mean}_{x \in X} \sum_{m \in m'} T[x, m] \f$ — the transport of a light
///    constant on each block (T' = A T U, A the camera mean, U the light replication), so every
///    row keeps its mass (transmittance) and relighting with the block-mean light `poolLight()`
///    is exact for lights constant on 2 × 2 blocks.
/// Sizes: camera and light halve, rounding up (an odd last row or column pools fewer pixels).
/// Map: the camera-to-light map is carried exactly (u' = u / 2 at x' = x / 2: the same linear
/// part, the offset halved); it stays the default scaling when every size is even.
/// Window: the smallest odd w' holding the pooled windows of every coarse pixel, computed from
/// the anchors (`coarsenWindow`): h' = ⌈h / 2⌉ when every size is even (w = 9 → 5 → 3 → 3), one
/// more where odd sizes or a non-integer ratio shift anchors (100×90 camera, 37×29 light:
/// 7 → 5 → 5 → 5). Coded LTMs are decoded row by row while
/// pooling: every level above 0 is banded.
///
/// The level a renderer uses follows the window's on-screen footprint — screen pixels per LTM
/// camera pixel (level 0), along one axis — like a mipmap: `chooseLevel`.
#pragma once

#include <vector>

#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"
#include "vitrail/model/parallel.h"

namespace vitrail {

/// The geometry of `geometry` pooled once (see the file comment), with window `window`.
BandGeometry coarsenGeometry(const BandGeometry& geometry, int window);
/// The smallest odd window holding every coarse pixel's pooled window (from the anchors).
int coarsenWindow(const BandGeometry& geometry);

/// One level coarser: 2 × 2 camera and light pooling (file comment). Banded result; the
/// metadata records `lod_level` (the source's + 1) and the source's window.
/// \throw InvalidArgument if the camera or light plane is a single pixel on both axes.
Ltm coarsen(const Ltm& ltm, int threads = 0);

/// Level `level` of `ltm`'s pyramid alone: `level` times `coarsen` (level 0 is a copy), the
/// levels in between dropped as they go (`LodPyramid::build` keeps them all).
/// \throw InvalidArgument if `level` < 0, or if a level has a single camera or light pixel left.
Ltm lodLevel(const Ltm& ltm, int level, int threads = 0);

/// Light for level `level`: `level` times 2 × 2 block means (an odd edge averages fewer cells).
Image poolLight(ConstImageView light, int level);

/// Options of `LodPyramid::build`.
struct LodOptions {
  /// Levels including level 0 (the LTM itself); 0 = until the camera's shorter side is below 16
  /// pixels or the light's below 4 (at most 12).
  int levels = 0;
  int threads = 0;
  Progress progress;
};

/// Mip-style level choice: \f$ \lfloor \log_2(1 / f) + \text{bias} \rfloor \f$ clamped to
/// [0, levels − 1], for footprint f = screen pixels per level-0 camera pixel (f ≥ 1: level 0).
/// `overrideLevel` ≥ 0 picks that level instead (the manual override).
/// \throw InvalidArgument if f is not positive and finite, or `levels` < 1;
///        OutOfRange if `overrideLevel` ≥ levels.
int chooseLevel(double footprint, int levels, int overrideLevel = -1, double bias = 0.0);

/// \brief Levels 0 (the LTM) to L − 1, each pooled from the one below.
class LodPyramid {
 public:
  LodPyramid() = default;
  /// \throw Cancelled if the progress callback said stop.
  static LodPyramid build(const Ltm& ltm, const LodOptions& options = {});

  int levels() const { return int(levels_.size()); }
  /// \throw OutOfRange naming the level and the count.
  const Ltm& level(int k) const;
  int chooseLevel(double footprint, int overrideLevel = -1, double bias = 0.0) const {
    return vitrail::chooseLevel(footprint, levels(), overrideLevel, bias);
  }
  /// Relights level k. `light` is either at level 0's light size (pooled here) or at level k's.
  Image relight(ConstImageView light, int k, int threads = 0) const;
  /// Bytes the levels take (`Ltm::bandBytes` summed).
  std::size_t bytes() const;

 private:
  std::vector<Ltm> levels_;
};

}  // namespace vitrail
