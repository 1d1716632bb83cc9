// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The baselines the paper compares eq. (10)/(11) against under natural light (Fig. 17).
///
/// Fig. 17 recovers one light transport function under outdoor light with (a) ℓ2 minimisation
/// with non-negativity — that is eq. (7), `recoverBanded`, not repeated here — (b) ℓ1–ℓ2
/// minimisation with non-negativity and (c) a block-sparse solution with non-negativity, and
/// shows all three failing (non-compact supports) where the dictionary prior succeeds.
/// Both recoveries below work per pixel n and channel c over the window's on-plane cells, with
/// the Gram \f$ G = L_n L_n^\top \f$ formed once per distinct window and light plane (as eq. 7):
///
///  - **ℓ1–ℓ2** (`recoverL1L2`): \f$ \min_{\tau \ge 0} \tfrac12 \|Y[n,:] - \tau L_n\|_2^2 + \lambda_n \|\tau\|_1 \f$.
///    With τ ≥ 0 the penalty is linear, \f$ \lambda_n \mathbf 1^\top \tau \f$: the penalised form of
///    eq. (10)'s solver with the identity as dictionary, solved exactly by
///    `L1BallSolver::solvePenalized` on the window Gram (KKT to `tolerance`; its degenerate-basis
///    handling keeps it exact when G is singular, P ≤ ν).
///    sklearn's `Lasso(positive=True, fit_intercept=False)` solves the same problem at
///    `alpha = λ / P`.
///  - **block-sparse** (`recoverBlockSparse`): the non-negative group lasso
///    \f$ \min_{\tau \ge 0} \tfrac12 \|Y[n,:] - \tau L_n\|_2^2 + \lambda_n \sum_g \sqrt{|g|}\, \|\tau_g\|_2 \f$
///    over blocks g of `block` × `block` window cells (the window tiled from its top-left
///    corner; edge blocks may be smaller; |g| counts a block's on-plane cells). Solved by
///    accelerated proximal gradient (FISTA on the Gram, step 1/λ_max(G), gradient-based
///    adaptive restart; the prox of the non-negative group penalty is "clip at zero, then
///    shrink the block") with a Newton polish on the current support every 100 iterations,
///    stopped when the KKT conditions hold to `tolerance` relative to
///    \f$ \max(\|b\|_\infty, \max_i G_{ii} \|\tau\|_\infty) \f$:
///    on a non-zero block, \f$ \nabla_i f + \lambda_g \tau_i / \|\tau_g\| = 0 \f$ where τ_i > 0 and
///    \f$ \nabla_i f \ge 0 \f$ where τ_i = 0; on a zero block, \f$ \|[-\nabla_g f]_+\|_2 \le \lambda_g \f$.
///    A solve that runs out of iterations keeps its (feasible, finite) iterate and is counted.
///
/// **λ rule** (both, `LambdaRule::Relative`, the default): λ_n = `lambda` × λ_max(n), where
/// λ_max is the smallest penalty giving τ = 0 for that pixel: \f$ \max(0, \max_i b_i) \f$ for ℓ1,
/// \f$ \max_g \|[b_g]_+\|_2 / \sqrt{|g|} \f$ for the group penalty (b = L_n y). A fraction of
/// λ_max is scale-free (it follows each pixel's brightness and the light's energy);
/// `lambda` = 0.05 (5%) is the default. `LambdaRule::Fixed` uses `lambda` as the absolute λ.
///
/// Non-finite observations are left out of the pixel's fit (`pixels_missing_frames`), as in
/// eq. (7). Metadata: `method`, `lambda_rule`, `lambda`, `underdetermined` (P ≤ ν: the problem
/// is still well posed for λ > 0, but the data alone do not determine τ — a warning says so;
/// P counts distinct illumination frames, `distinct_frames`, since a repeated frame adds no
/// information),
/// `solver_failures` (solves that did not report success or whose KKT violation exceeds the
/// tolerance), `max_kkt_violation`, `solves`, `grams`, and for the group lasso
/// `block`, `iterations` (total), `max_iterations_used`. Warnings are one per line under `warning`.
#pragma once

#include <string>

#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"
#include "vitrail/model/parallel.h"
#include "vitrail/recovery/banded.h"

namespace vitrail {

/// How the baselines' penalty λ is chosen per pixel.
enum class LambdaRule {
  Relative,  ///< λ_n = lambda × λ_max(n), the smallest penalty that zeroes pixel n
  Fixed,     ///< λ_n = lambda for every pixel and channel
};
/// "relative", "fixed".
const char* lambdaRuleName(LambdaRule rule);
/// The rule named `name`. \throw InvalidArgument naming the rules.
LambdaRule lambdaRuleFromName(const std::string& name);

/// Options of `recoverL1L2`.
struct L1L2RecoveryOptions {
  int threads = 0;                            ///< 0 = every core
  LambdaRule lambdaRule = LambdaRule::Relative;
  double lambda = 0.05;                       ///< fraction of λ_max (Relative) or absolute λ (Fixed), ≥ 0
  double tolerance = 1e-10;                   ///< relative KKT tolerance of each NNLS solve
  double saturation = kAutoSaturation;        ///< see BandedRecoveryOptions::saturation
  bool warmStart = true;                      ///< start from the neighbouring pixel's support
  Progress progress;                          ///< fraction done; return false to cancel
};

/// ℓ1–ℓ2 with non-negativity (Fig. 17b): a banded LTM. Y `(P, H_c, W_c, C)`, L `(P, H_l, W_l, C or 1)`.
/// \throw InvalidArgument naming the mismatch, a non-finite illumination or a bad λ;
///        Cancelled if the progress callback said stop.
Ltm recoverL1L2(ConstStackView Y, ConstStackView L, const BandGeometry& geometry,
                const L1L2RecoveryOptions& options = {});

/// Options of `recoverBlockSparse`.
struct BlockSparseRecoveryOptions {
  int threads = 0;
  int block = 3;                              ///< block side in window cells (1 = plain ℓ1)
  LambdaRule lambdaRule = LambdaRule::Relative;
  double lambda = 0.05;                       ///< fraction of λ_max (Relative) or absolute λ (Fixed), ≥ 0
  double tolerance = 1e-7;                    ///< relative KKT tolerance (see the file comment)
  double saturation = kAutoSaturation;        ///< see BandedRecoveryOptions::saturation
  int maxIterations = 20000;                  ///< proximal-gradient iterations per solve
  bool warmStart = true;                      ///< start from the neighbouring pixel's solution
  Progress progress;
};

/// Block-sparse with non-negativity (Fig. 17c), the non-negative group lasso: a banded LTM.
/// \throw InvalidArgument naming the mismatch or a bad option; Cancelled on request.
Ltm recoverBlockSparse(ConstStackView Y, ConstStackView L, const BandGeometry& geometry,
                       const BlockSparseRecoveryOptions& options = {});

}  // namespace vitrail
