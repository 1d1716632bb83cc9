// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Frame screening before a recovery under natural light (Sec. VII-C): find the frames
///        that would poison it — too dark (night), saturated, or with the sun directly behind
///        the window (a directional outlier the banded model does not describe, Sec. VI-B).
///
/// The Rose window's 180 pairs lost 42 that way. Per frame p the statistics are:
///  - **brightness**: the frame's mean luminance (Rec.709 weights; the mean channel for C ≠ 3)
///    over the ensemble's median frame luminance. Below `darkFraction` → "dark".
///  - **saturation**: the fraction of pixel-channels at or above a clip level (`lightClip` on the
///    illuminations, `observationClip` on the observations; 0 skips the test). Above
///    `maxSaturated` → "saturated".
///  - **peak-to-mean**: the frame's brightest pixel luminance over its mean luminance. The sun's
///    disc puts thousands of times the sky's radiance into a few pixels, clouds and bright sky
///    patches stay within a factor of a few. Above `maxPeakToMean` → "sun_behind". The robust
///    z-score of log(peak-to-mean) against the ensemble (median, 1.4826 × MAD) is reported too.
///  - **duplicates** (optional, `duplicateTolerance` > 0): a frame whose brightness-normalised
///    image differs from an earlier kept one by less than that relative RMS adds no equation →
///    "duplicate".
/// Observations `Y` (optional) are screened for darkness and saturation as well (a camera clips
/// before the light plane's sun is measured). Reasons are tested in the order dark, saturated,
/// sun_behind, duplicate; the first that applies is reported. User overrides come last: frames
/// in `keep` are kept whatever their scores (reason "kept by user: <was>"), frames in `reject`
/// are rejected ("rejected by user").
#pragma once

#include <string>
#include <vector>

#include "vitrail/model/image.h"

namespace vitrail {

struct ScreeningOptions {
  double darkFraction = 0.05;        ///< "dark" below this fraction of the median frame luminance
  double lightClip = 0;              ///< saturation level of the illuminations (0: no test)
  double observationClip = 0;        ///< saturation level of the observations (0: no test)
  double maxSaturated = 1e-3;        ///< tolerated fraction of saturated pixel-channels per frame
  double maxPeakToMean = 25.0;       ///< "sun_behind" above this peak-to-mean luminance ratio
  double duplicateTolerance = 0;     ///< relative RMS below which a frame duplicates a kept one (0: off)
  std::vector<int> keep;             ///< user override: always keep
  std::vector<int> reject;           ///< user override: always reject
};

/// Scores and verdict of one frame.
struct FrameScreening {
  int index = 0;
  bool keep = true;
  std::string reason;          ///< "" when kept on its merits; see the file comment
  double brightness = 0;       ///< mean luminance / ensemble median
  double observationBrightness = -1;  ///< the same on Y (−1 without observations)
  double saturation = 0;       ///< saturated fraction of the illumination
  double observationSaturation = -1;  ///< of the observations (−1 without)
  double peakToMean = 0;
  double peakScore = 0;        ///< robust z of log(peak-to-mean) in the ensemble
  int duplicateOf = -1;        ///< the kept frame it duplicates
  double duplicateDistance = -1;  ///< relative RMS to the closest earlier kept frame (−1 when not tested)
};

struct ScreeningReport {
  std::vector<FrameScreening> frames;
  std::vector<int> kept, rejected;
  double medianLuminance = 0;
};

/// Screens the illumination frames `L` `(P, H_l, W_l, C)` and, if `Y` is non-empty
/// (`Y.data != nullptr`), the observations `(P, H_c, W_c, C_y)` paired with them.
/// \throw InvalidArgument naming the problem: an empty stack, Y with another frame count, a
///        non-finite value (frame, pixel, channel), a negative threshold, an override index out of
///        range or listed in both `keep` and `reject`.
ScreeningReport screenFrames(ConstStackView L, const ScreeningOptions& options = {}, ConstStackView Y = {});

}  // namespace vitrail
