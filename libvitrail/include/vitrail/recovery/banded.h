// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Controlled, one-off recovery of a banded LTM, eq. (7).
///
/// For every camera pixel n and channel c,
/// \f$ \tau_n = \arg\min_{\tau \ge 0} \| Y[n,:] - \tau L_n \|_2 \f$ over the cells of its window
/// that lie on the light plane. The ν×ν Gram matrix \f$ L_n L_n^\top \f$ is formed once per
/// distinct window and light channel and shared by all the camera pixels and output channels
/// that use it (several camera pixels share a window when the camera is finer than the light;
/// every channel shares it under white light — given as one light channel, or as identical
/// channels, which are detected).
///
/// Outcomes are reported in the LTM's metadata (keys below), never by NaN:
///  - `underdetermined` (0/1): P ≤ ν, P counting distinct light frames (`distinct_frames`: a
///    repeated frame adds nothing), so (7) has many minimisers; the returned one is the
///    sparse non-negative solution Lawson–Hanson reaches from zero. A warning says so.
///  - `solver_failures`: pixel-channels whose solve did not reach the KKT tolerance (still
///    feasible and finite); `max_kkt_violation`; `fallbacks`; `grams` (distinct Grams formed)
///    and `solves`.
///  - `ill_conditioned_windows`, `max_window_condition` (when P > ν): windows whose
///    \f$ \kappa(L_n) \f$ exceeds 1e3 — estimated from below, by the ratio of the largest to the
///    smallest diagonal entry of the Cholesky factor of \f$ L_n L_n^\top \f$ — where (7) is solved exactly but
///    0.1% noise may reach the size of the signal (natural light, Fig. 17a); 1e30 stands for
///    singular (a cell never lit). A warning says so.
///  - `pixels_missing_frames`: pixel-channels whose observation had non-finite values in some
///    frames; those frames were left out of that pixel's fit.
#pragma once

#include <string>
#include <vector>

#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"
#include "vitrail/model/parallel.h"

namespace vitrail {

/// Options of `recoverBanded`.
/// Option value of `saturation` (in every recovery's options): find the level in the stack.
constexpr double kAutoSaturation = -1;

struct BandedRecoveryOptions {
  int threads = 0;             ///< 0 = every core
  /// Observations at or above this level are left out of their pixel's fit (`saturationLevel`:
  /// kAutoSaturation finds a clip in the stack, +inf uses every finite value).
  double saturation = kAutoSaturation;
  double tolerance = 1e-10;    ///< relative KKT tolerance of each NNLS solve
  bool warmStart = true;       ///< start each solve from the neighbouring pixel's free set
  Progress progress;           ///< fraction done; return false to cancel (throws Cancelled)
};

/// Recovers the banded LTM from observations `Y` `(P, H_c, W_c, C)` and illuminations `L`
/// `(P, H_l, W_l, C_l)`, C_l = C or 1 (white light).
/// \throw InvalidArgument naming the mismatch (frame counts, sizes, channels) or the first
///        non-finite illumination value (frame, pixel, channel).
/// \throw Cancelled if the progress callback asked to stop.
Ltm recoverBanded(ConstStackView Y, ConstStackView L, const BandGeometry& geometry,
                  const BandedRecoveryOptions& options = {});

/// Checks that `Y` and `L` fit `geometry` and each other, and that some light reached the glass
/// (an all-zero illumination stack determines nothing); shared by every recovery method.
/// \throw InvalidArgument with a message that starts with `who`.
void checkAcquisition(ConstStackView Y, ConstStackView L, const BandGeometry& geometry, const char* who);

/// Number of distinct illumination frames (bit-identical frames counted once): a repeated frame
/// adds no information, so under-determination is judged on this count, not on P.
int distinctFrames(ConstStackView L);
/// The distinct frames themselves: the first of each set of bit-identical ones, in order.
std::vector<int> distinctFrameIndices(ConstStackView L);

/// The level at or above which observations count as saturated, for a `saturation` option: a
/// positive level as given; +inf none; kAutoSaturation the stack's largest finite value when at
/// least 0.1 % of its finite values (and at least four) equal it exactly — a sensor's clip, which
/// noisy unclipped data reach once — else none (+inf). A saturated value says only "at least
/// this much": fitting it as the value biases every weight of the pixel low.
/// \throw InvalidArgument (starting with `who`) for 0, NaN or a negative value other than auto.
float saturationLevel(ConstStackView Y, double option, const char* who);

/// Library warnings attached to an LTM's metadata under `warning` (one per line).
void addWarning(Ltm& ltm, const std::string& text);

/// Writes `saturated_observations` (and `saturation_level` when one applied) to the LTM's
/// metadata, and a warning when observations were left out for it.
void describeSaturation(Ltm& ltm, ConstStackView Y, float level, double option, std::int64_t saturated);

}  // namespace vitrail
