// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Sparse recovery in a material dictionary: eqs. (10), (11) and (12), giving coded LTMs.
///
/// For every camera pixel n and output channel c, with the dictionary D (K unit-mass atoms of
/// the window w_d × w_d):
///  - eq. (10): \f$ \alpha_n = \arg\min \|Y[n,:] - \alpha D L_n\|_2 \f$ s.t.
///    \f$ \|\alpha\|_1 \le \mu_n,\ \alpha \ge 0 \f$, and \f$ \tau_n = \alpha_n D \f$;
///  - eq. (11), surface irregularities, `shift` = δ > 0: the same solve for every translated
///    window \f$ W_n^r \f$, r ∈ [−δ, δ]², and \f$ T[n,:] = \frac{1}{R} \sum_r t_n^r \f$ (R = (2δ+1)²)
///    — or, `ShiftMode::Joint`, one solve over all atoms at all translations at once. The
///    joint cone (R K atoms) can represent the glass better, but only data that out-number the
///    material's support can choose among its atoms. `ShiftMode::Auto` (default) therefore takes
///    Joint when P exceeds the support's cells v² (the dictionary's `support` provenance; ν/2
///    if absent); below that it fits the centre window alone, because there the translations
///    only add freedom the data cannot pin down. The figures for each mode (SNR of T by P) are
///    bench/bench_recovery_choices.py's (bench/results/recovery_choices.json; on its 48² slab
///    the average matches or beats Auto at every P measured, docs/decisions.md). The
///    Appendix's average stays available as `ShiftMode::Average`;
///    "P" there is the number of directions of light the data resolve (eigenvalues of the window
///    Grams above a 1% noise floor, metadata `resolved_frames`): min(P, ν) for controlled
///    patterns, far fewer under natural light (~20 of 105 sky frames), where Auto therefore fits
///    the centre window;
///  - eq. (12), `coupled`: under spectrally uniform natural light each output channel reads
///    all three light channels, \f$ \tau_n = [\alpha_{n1} D\ \alpha_{n2} D\ \alpha_{n3} D] \f$ over
///    the stacked window \f$ L_n^{rgb} \f$, each block ≥ 0 with its own l1 cap.
///
/// **μ, the l1 radius.** Atoms have unit mass, so \f$ \|\alpha\|_1 \f$ is the pixel's total
/// transmittance \f$ \sum_m T[n, m] \f$ (docs/method.md, "The l1 radius μ"), which the data
/// estimate. Rule `MuRule::Auto` (documented, truth-free): a first pass solves without a cap
/// (μ = ∞, the dictionary's non-negative cone alone); each row's mass m_n is its transmittance
/// estimate.
/// Masses above `muScale` × the 99th percentile of their channel are outliers (a fit that ran
/// away on an ill-conditioned window); only those rows are solved again with μ_n equal to
/// that bound. Measured on simulated slabs under Gaussian patterns, a cap that binds on
/// ordinary pixels (even the true transmittance) only shrinks them and costs SNR, so the rule
/// leaves them alone. `MuRule::Fixed` uses `mu` everywhere, `MuRule::PerPixel` a caller's map
/// (e.g. from a floodlit frame), `MuRule::Unbounded` stops after the first pass.
///
/// **Compact codes** (`prune`, default on): the solves' rows are then pruned and refit on the
/// same data (recovery/code_pruning.h), the `pruned_*` metadata recording it.
///
/// Outcomes go to the LTM's metadata (never NaN): `solver_failures`, `max_kkt_violation`,
/// `mean_terms`, `mu_rule`, `shift`, `pixels_missing_frames`, plus warnings.
#pragma once

#include <string>
#include <vector>

#include "vitrail/learning/dictionary.h"
#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"
#include "vitrail/model/parallel.h"
#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/code_pruning.h"

namespace vitrail {

/// How eq. (10)'s l1 radius μ is chosen per pixel.
enum class MuRule {
  Auto,       ///< uncapped fit; rows whose mass exceeds muScale × the channel's 99th percentile are capped there
  Fixed,      ///< `mu` for every pixel and channel
  PerPixel,   ///< `muMap`, (H_c, W_c, C)
  Unbounded,  ///< no cap (μ = ∞): the non-negative cone of the dictionary only
};

/// How eq. (11) combines translated windows.
enum class ShiftMode {
  Auto,     ///< Joint when the resolved frames exceed v² (the support cells), else the centre window only
  Average,  ///< the paper's Appendix: one solve per translation, rows averaged
  Joint,    ///< one solve over every atom at every translation (the enlarged window)
};
/// "auto", "average", "joint".
const char* shiftModeName(ShiftMode mode);
/// The mode named `name`. \throw InvalidArgument naming the modes.
ShiftMode shiftModeFromName(const std::string& name);

struct SparseRecoveryOptions {
  int threads = 0;
  MuRule muRule = MuRule::Auto;
  double mu = 1.0;            ///< MuRule::Fixed
  Image muMap;                ///< MuRule::PerPixel, (H_c, W_c, C)
  /// When not empty, per row (pixel, channel, slot; `Ltm::rowIndex` order) whether to solve it;
  /// the others stay empty and cost nothing (a tiled job's second pass solves its outliers so).
  /// Not with MuRule::Auto.
  std::vector<char> solveOnly;
  double muScale = 1.0;       ///< MuRule::Auto: the outlier bound is muScale × the 99th percentile
  int shift = 0;              ///< δ of eq. (11), in light pixels
  ShiftMode shiftMode = ShiftMode::Auto;
  bool coupled = false;       ///< eq. (12)
  double tolerance = 1e-8;    ///< relative KKT tolerance of each solve
  double dropBelow = 1e-6;    ///< code weights below this fraction of the row's largest are dropped
  bool warmStart = true;      ///< start from the neighbouring pixel's code
  double saturation = kAutoSaturation;  ///< see BandedRecoveryOptions::saturation
  /// Solve on a working set of atoms (those the neighbouring pixels' codes use), each solution
  /// checked against the whole dictionary and re-solved with the violating atoms until none is
  /// left: the same certified optimum, at a fraction of the cost when the design has many more
  /// atoms (K, or K·(2δ+1)² jointly) than a window's codes use (bench/bench_sparse.py --scale
  /// measures both). Off: every solve over the whole design, as before.
  bool workingSet = true;
  /// Compact codes (recovery/code_pruning.h): after the solves, every row is pruned by backward
  /// elimination against the same data and its kept terms refit, within the row's l1 caps
  /// (those of Fixed / PerPixel, and the outlier caps of Auto). Measured on simulated slabs
  /// (P = 105, 1% noise): about half the terms and no loss of relit PSNR (the full cone fit
  /// spends its extra atoms on noise). `pruning.rowCaps`, `threads` and `progress` are set here.
  bool prune = true;
  CodePruningOptions pruning;
  Progress progress;
};

/// Recovers a coded LTM from observations `Y` `(P, H_c, W_c, C)` and illuminations `L`
/// `(P, H_l, W_l, C_l)` (C_l = C or 1) in the dictionary `dict`. `geometry.window()` must be
/// the dictionary's window; the result's window is w_d + 2δ.
/// `solvedMasses`, when given, receives per row (pixel, channel, slot; `Ltm::rowIndex` order) the
/// l1 mass of the row's final solve before pruning — what mu = 'auto' ranks (a tiled job's first
/// pass ranks them across tiles).
/// \throw InvalidArgument naming the mismatch; Cancelled if the progress callback said stop.
Ltm recoverSparse(ConstStackView Y, ConstStackView L, const BandGeometry& geometry, const Dictionary& dict,
                  const SparseRecoveryOptions& options = {}, std::vector<double>* solvedMasses = nullptr);

/// The dictionary's atoms as a coded LTM refers to them.
std::shared_ptr<const AtomSet> atomSetOf(const Dictionary& dict);

}  // namespace vitrail
