// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Compact coded LTMs: backward elimination of code terms against the acquisition data,
/// with a non-negative least-squares refit (debiasing) of the kept support.
///
/// The l1-ball / cone fits of eqs. (10)–(12) under noise keep many small atoms (20–27 terms a
/// row), most of them fitting noise; a coded file is ≤ 1/8 of the float32 band only at a
/// handful of terms a row. Dropping small weights alone loses badly (measured, 32² slab, K = 256:
/// keeping the mass's top 95% costs 12 dB of relit PSNR), because the dropped atoms' mass is
/// not given back to the kept ones. Here every row (pixel n, output channel c, all its light
/// slots together) is re-solved on its own data:
///
///  1. the row's terms t (atom k_t at shift (dx_t, dy_t), slot s_t) give the design rows
///     \f$ b_t = \mathrm{shift}(D_{k_t})\, L^{s_t}_n \f$ (1 × P) over the LTM's window, so
///     \f$ Q = B B^\top \f$, \f$ q = B y \f$ and RSS(α) = yᵀy − 2qᵀα + αᵀQα, with y = Y[:, n, c];
///  2. the full support is refit (non-negative least squares, within the row's l1 caps when it
///     has any), giving RSS₀ and the noise estimate \f$ \hat\sigma^2 = \mathrm{RSS}_0 / (P - s) \f$
///     — when elimination runs (below); otherwise the row keeps its own weights and their RSS
///     (a refit of an averaged eq. (11) row over-fits light that resolves few directions);
///  3. backward elimination: the term with the smallest removal cost \f$ \alpha_j^2 /
///     (Q_{FF}^{-1})_{jj} \f$ (the exact RSS increase of an unconstrained refit) is dropped and the
///     rest refit; this repeats while the RSS increase of each removal is at most
///     `significance` × σ̂² — a backward stepwise F-test (2 ≈ AIC, ln P ≈ BIC) — and while the
///     total increase stays within `maxRssIncrease` × RSS₀ and each slot's mass (what smooth
///     light sees) stays within `massTolerance` standard errors of the full fit's. `maxTerms`
///     forces removals past that. Elimination runs only when the illuminations resolve the
///     window (`minResolvedFraction`): under natural skies, which resolve about a quarter of its
///     directions, a term is cheap to remove only because the data cannot see it, and light the
///     acquisition never showed sees it missing (64² slab: −2 dB relit by a checkerboard).
///
/// The kept weights are the refit's, so the pruned row explains the data as well as the test
/// allows, and stays non-negative and inside its caps; each slot is then scaled back to the
/// full fit's mass (`keepMass`). Weights are finally rounded to a few mantissa bits (relative
/// error ≤ 2^-(bits+1)), by default per row the fewest (3 to 10) whose rounding the row's data
/// cannot see: the RSS rises by ≤ σ̂² (one noise draw's worth) and no slot's mass moves by
/// more than 0.15 of its standard error. A fixed count under-serves accurate rows and over-serves
/// noisy ones: 7 bits cost a 64² homogeneous slab (relit at 59 dB) 0.85 dB. Rounded weights of
/// ≤ 10 bits are half floats, which the file stores losslessly as HALF (docs/ltm_file_format.md).
#pragma once

#include <cstdint>
#include <vector>

#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"
#include "vitrail/model/parallel.h"
#include "vitrail/recovery/banded.h"

namespace vitrail {

/// `CodePruningOptions::weightBits`: the fewest bits per row that the row's data cannot see.
inline constexpr int kAutoWeightBits = -1;

struct CodePruningOptions {
  /// Largest RSS increase of one removal, in units of the row's noise variance σ̂²
  /// (0: only terms the refit itself sets to zero are dropped). Measured with the defaults
  /// (simulated slabs, P = 105, 1% noise, K = 256, δ = 0, bench/bench_code_size.py), terms a
  /// row, relit PSNR under natural-like light and file against the float32 band: 48²
  /// heterogeneous 20.4 → 11.1, −0.01 dB, 0.334 → 0.105; 64² heterogeneous 22.4 → 11.6,
  /// +0.30 dB, 0.357 → 0.101; 64² homogeneous 7.2 → 3.2, −0.03 dB, 0.121 → 0.044.
  double significance = 8.0;
  /// Largest total RSS increase of a row, as a fraction of its full-support RSS.
  double maxRssIncrease = 1.0;
  /// Largest change of a slot's mass (its response to uniform light: Σ weight × on-plane atom
  /// mass) in units of that mass's standard error in the full fit, σ̂ (hᵀ Q_FF⁻¹ h)^½. Smooth
  /// natural light sees mostly the mass, which Gaussian patterns' RSS weighs little: without
  /// this bound (and without `keepMass`), pruning a homogeneous slab cost 3 dB of relit PSNR
  /// while the SNR of T rose. With `keepMass` the total is restored, and the bound only limits
  /// how far mass may move within the window: 1 against 0.5 takes 48² heterogeneous codes from
  /// 12.4 to 11.1 terms a row at the same relit PSNR (2: 10.4, but the SNR of T falls by 1.5 dB
  /// on a 24² slab at K = 48, against 1.3 at 1 and 0.8 at 0.5).
  double massTolerance = 1.0;
  /// Scale each pruned slot's weights back to the full fit's mass (within its l1 cap) before
  /// rounding. Removing small positive terms loses mass that the refit does not fully give
  /// back, with the same sign at every pixel: a bias that smooth light sees over the whole
  /// window (measured, 32² homogeneous slab: mean mass change −3.5e-4 ± 3.6e-4, relit PSNR
  /// −0.69 dB; with the rescale −0.02 dB).
  bool keepMass = true;
  /// Backward elimination runs only when the illuminations resolve at least this fraction of
  /// the directions they could, min(P, ν) (`resolvedDirections`, recovery/windows.h): controlled
  /// patterns resolve all of them, natural skies about a quarter. Otherwise rows keep their
  /// weights and are only rounded (metadata `pruned_elimination` = 0). 0 = always eliminate.
  double minResolvedFraction = 0.5;
  /// Hard limit on terms per row and channel (all slots together); 0 = none.
  int maxTerms = 0;
  /// Mantissa bits kept per weight (round to nearest): kAutoWeightBits (the default) chooses
  /// per row as in the file comment; 0–23 fixes them (23 keeps float32 weights as they are).
  int weightBits = kAutoWeightBits;
  /// Per row r (as `Ltm::rowIndex`) the l1 cap of its refit (+∞ = none); empty: no caps.
  std::vector<double> rowCaps;
  /// Observations at or above this level are left out like missing ones (recovery/banded.h's
  /// `saturationLevel`: kAutoSaturation finds a clip in the stack; +inf none).
  double saturation = kAutoSaturation;
  int threads = 0;
  Progress progress;
};

/// What a pruning did (also written to the LTM's metadata as `pruned_*`).
struct CodePruningReport {
  std::int64_t termsBefore = 0;
  std::int64_t termsAfter = 0;
  double meanTermsBefore = 0;  ///< per row (pixel, channel, slot)
  double meanTermsAfter = 0;
  /// Mean over rows with data of (RSS after − RSS before) / RSS before, the data-fit cost.
  double meanRssIncrease = 0;
  double meanWeightBits = 0;  ///< mantissa bits kept, mean over rows with terms
  int resolvedDirections = 0;  ///< of the illuminations (see minResolvedFraction)
  bool eliminated = true;      ///< whether backward elimination ran
  std::int64_t pixelsMissingFrames = 0;
};

/// Prunes and refits the codes of a coded LTM against the observations `Y` `(P, H_c, W_c, C)`
/// and illuminations `L` `(P, H_l, W_l, C_l)` it was recovered from (see the file comment).
/// Non-finite observations are left out of their pixel's fit. Rows without terms stay empty.
/// \throw InvalidArgument if the LTM is not coded or the data do not fit its geometry;
///        Cancelled if the progress callback said stop (the LTM is then unchanged).
CodePruningReport pruneCodes(Ltm& ltm, ConstStackView Y, ConstStackView L, const CodePruningOptions& options = {});

/// Data-free compaction: keeps each row's `maxTerms` largest weights (0 = all) and rounds
/// weights to `weightBits` mantissa bits. Without data the dropped mass is not refit: prefer the
/// overload with data. \throw InvalidArgument if the LTM is not coded or an option is out of range.
CodePruningReport pruneCodes(Ltm& ltm, int maxTerms, int weightBits = 23);

/// `value` rounded to nearest with `bits` (0..23) mantissa bits kept (float32: 23 = unchanged).
float roundMantissa(float value, int bits);

}  // namespace vitrail
