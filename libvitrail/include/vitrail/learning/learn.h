// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Learning the material priors (Algorithm 1): alternating l1 sparse coding and a
///        least-squares dictionary update, and coding with a learned dictionary.
///
/// Problem. Given the training container B (unit-l2 vectors b, `training_set.h`), find a
/// non-negative D (K atoms d_k of ν = w² cells) by alternating, as Algorithm 1:
///  - **coding**: \f$ \alpha_b = \arg\min \|\alpha\|_1 \ \text{s.t.}\ \|b - \alpha D\|_2 \le \epsilon,\ \alpha \ge 0 \f$
///    (with an optional cap on the non-zeros), solved exactly by the positive-Lasso homotopy
///    (`solvers/homotopy.h`) in Gram form with \f$ Q = D D^\top \f$ shared by the batch;
///  - **dictionary update**: \f$ \min_D \tfrac12 \sum_b \|b - \alpha_b D\|_2^2 \f$ over
///    \f$ \{D \ge 0,\ \|d_k\|_2 \le 1\} \f$ for the fixed codes, by block-coordinate descent on
///    the sufficient statistics \f$ A = \sum \alpha^\top\alpha \f$ (K×K), \f$ B = \sum \alpha^\top b \f$
///    (K×ν): each atom in turn is set to its exact constrained minimiser (Mairal, Bach, Ponce &
///    Sapiro 2010, Alg. 2 — the update SPAMS' trainDL uses), so no sweep increases the objective.
///
/// Objective (`LearningRecord`): the l2 step's \f$ \tfrac12 \sum_b \|b - \alpha_b D\|^2 \f$ per vector,
/// with the codes of the l1 step; the history also follows the sparsity (mean ||α||₁, non-zeros).
///
/// Schedule. With `batchSize` ≥ the training size (or 0) the learner runs **full batch**: each
/// iteration codes every vector, sets A and B exactly and sweeps the atoms until they settle
/// (Algorithm 1 literally). Otherwise it runs Mairal et al.'s **online mini-batch** scheme: each
/// epoch visits the (shuffled) set in mini-batches; after coding a batch, A and B are updated
/// with their forgetting weight β_t = (θ + 1 − η)/(θ + 1) (θ = tη for t < η, η² + t − η after; η
/// the batch size, t the batch count) and the atoms get `sweeps` block-coordinate sweeps.
/// Stopping: after an epoch in which neither the objective nor the mean ||α||₁ changed by more
/// than `tolerance` relatively, or after `epochs` epochs (on pooled LTFs the quality saturates
/// within a few epochs: most of it comes in the first). Initialisation: K distinct random
/// training vectors (seeded). Between epochs, atoms no code used and near-duplicate atoms
/// (cosine > 0.995) are re-seeded with the training vectors that were represented worst. At the
/// end the atoms are rescaled to unit mass. Coding is parallel over the batch (`parallelFor`),
/// one solver per thread sharing Q, no allocation per vector.
///
/// Cost: per vector, O(K ν) for q = D b plus O(K s) per path step (s non-zeros); per mini-batch,
/// O(K² ν) for the sweep and for Q. K = 1024 from 1.9M pooled vectors took 6 min an epoch on the
/// 2-core development machine (loaded); 300k vectors reach the same SNR.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "vitrail/learning/dictionary.h"
#include "vitrail/learning/training_set.h"
#include "vitrail/model/parallel.h"
#include "vitrail/solvers/homotopy.h"

namespace vitrail {

struct LearnOptions {
  int atoms = 256;             ///< K
  double epsilon = 0.05;       ///< coder's residual bound, relative: ||b − αD|| ≤ ε ||b|| (ε in [0, 1))
  int maxNonZeros = 0;         ///< cap on the non-zeros of a code (0 = none beyond ν)
  int batchSize = 1024;        ///< mini-batch size η (0, or ≥ the training size: full batch)
  int epochs = 10;             ///< most epochs (full batch: iterations)
  double tolerance = 1e-2;     ///< stop when objective and mean ||α||₁ change by ≤ tolerance, relatively
  int sweeps = 1;              ///< block-coordinate sweeps per mini-batch
  int fullBatchSweeps = 30;    ///< most sweeps per full-batch iteration (stops earlier when settled)
  std::int64_t evaluationSize = 16384;  ///< vectors coded for the final report (0 = all)
  std::uint64_t seed = 0;
  int threads = 0;             ///< 0 = all cores
  std::string material;        ///< recorded in the metadata
  Progress progress;           ///< fraction of the epoch budget done; false cancels (throws Cancelled)
};

/// Learns a dictionary from a training set (Algorithm 1, second part). The result's metadata
/// records the options, the training set's provenance, the final representation SNR / residual /
/// sparsity on (a sample of) the training set, epochs, mini-batch iterations, whether it
/// converged and the library version; its history has one record per epoch.
/// \throw InvalidArgument on an empty training set or bad options; Cancelled if the progress
///        callback asked to stop.
Dictionary learnDictionary(const TrainingSet& set, const LearnOptions& options);

/// Algorithm 1 whole: pools B from the LTMs (`buildTrainingSet`), then learns.
Dictionary learnDictionary(const std::vector<const Ltm*>& ltms, const TrainingSetOptions& pooling,
                           const LearnOptions& options);

/// Block-coordinate dictionary update for fixed codes (Mairal et al. 2010, Alg. 2), in place.
/// `atoms` holds D transposed (ν×K, atom k = column k), `A` = Σ αᵀα (K×K), `B` = Σ bᵀα (ν×K, i.e.
/// the transpose of Σ αᵀ b). Each sweep sets every atom k with A_kk > 0 to
/// \f$ \Pi(d_k + (B_k - D A_k)/A_{kk}) \f$, Π the projection onto {d ≥ 0, ||d||₂ ≤ 1}: the exact
/// minimiser of `surrogateObjective` over atom k, others fixed. Atoms with A_kk = 0 (unused) are
/// left alone. Stops after `maxSweeps` sweeps or when no atom moved by more than `tolerance`
/// (l2); returns the sweeps done.
int updateAtoms(Eigen::Ref<Eigen::MatrixXd> atoms, const Eigen::Ref<const Eigen::MatrixXd>& A,
                const Eigen::Ref<const Eigen::MatrixXd>& B, int maxSweeps = 1, double tolerance = 0);

/// \f$ \tfrac12 \operatorname{tr}(D^\top D A) - \operatorname{tr}(D^\top B) \f$ (column convention as
/// `updateAtoms`): \f$ \tfrac12 \sum_b \|b - \alpha_b D\|^2 \f$ minus the constant \f$ \tfrac12 \sum_b \|b\|^2 \f$.
double surrogateObjective(const Eigen::Ref<const Eigen::MatrixXd>& atoms, const Eigen::Ref<const Eigen::MatrixXd>& A,
                          const Eigen::Ref<const Eigen::MatrixXd>& B);

/// Options of `encode`.
struct CodingOptions {
  double epsilon = 0.05;  ///< residual bound relative to each signal: ||b − αD|| ≤ ε ||b|| (0 = off)
  int maxNonZeros = 0;    ///< cap on the non-zeros (0 = none beyond ν, the most a code can use)
  double lambda = 0;      ///< λ floor of the path (0 = none): the penalised problem at that λ
  bool refit = false;     ///< refit the chosen support by non-negative least squares (undoes the l1 shrinkage)
  int threads = 0;
};

/// Per-signal outcome of `encode`.
struct CodingReport {
  std::vector<double> lambda;     ///< final λ of the unit-l2 problem
  std::vector<double> residual;   ///< ||b − αD||₂
  std::vector<int> nonZeros;
  std::vector<HomotopySolver::Stop> stop;
};

/// Sparse-codes n signals (n × ν row-major) with the dictionary: the coding step of Algorithm 1
/// (positive-Lasso homotopy) run on the atoms rescaled to unit l2 norm, the codes returned for
/// the stored unit-mass atoms (n × K row-major float), so that signal ≈ codes · atoms. With
/// `refit`, the coefficients on the chosen support are refitted by non-negative least squares
/// (a relaxed Lasso: same sparsity pattern or a subset, smaller residual, no longer min-l1).
/// \throw InvalidArgument on an empty dictionary or bad options.
std::vector<float> encode(const Dictionary& dict, const float* signals, std::int64_t count,
                          const CodingOptions& options = {}, CodingReport* report = nullptr);

}  // namespace vitrail
