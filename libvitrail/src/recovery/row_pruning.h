// SPDX-License-Identifier: Apache-2.0
// One row of code pruning (internal to prune_codes and recover_sparse): the refit, backward
// elimination, mass rescale and weight rounding of recovery/code_pruning.h's file comment, on a
// row's least-squares problem in Gram form.
//
// Why apart from pruneCodes: the decisions need only the row's quadratic — Q = B Bᵀ and q = B y
// over its terms' design rows, yᵀy and the usable frame count — which prune_codes forms from the
// observations (P × terms products per row), while recover_sparse already holds the window Gram
// G it solved with, so Q = A_F G A_Fᵀ over the code's support costs it a fraction of that
// (bench/bench_scale.py: pruning was ~35 % of the solves' time at K = 1024). Both callers run the
// same decisions on the same quadratic, to rounding.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <utility>
#include <vector>

#include "vitrail/recovery/code_pruning.h"
#include "vitrail/solvers/l1ball.h"
#include "vitrail/solvers/nnls.h"

namespace vitrail::detail {

/// A row's problem: its terms e = 0..n−1 (all slots of one pixel and output channel).
struct RowProblem {
  Eigen::MatrixXd Q;         ///< n × n, B Bᵀ (B: the terms' design rows over the usable frames)
  Eigen::VectorXd q;         ///< B y
  Eigen::VectorXd weights;   ///< the row's own weights (what its solves gave)
  double yy = 0;             ///< yᵀy
  int frames = 0;            ///< usable frames (the noise estimate's degrees of freedom)
  std::vector<int> slot;     ///< slot of each term
  std::vector<double> h;     ///< on-plane mass of each term's shifted atom (uniform light's response)
  std::vector<double> cap;   ///< per slot l1 cap (+inf = none)
  bool capped = false;       ///< any finite cap
};

/// What a row keeps: (term index, weight) in term order, weights rounded as the options say.
struct PrunedRow {
  std::vector<std::pair<int, float>> kept;
  double rssIncrease = 0;  ///< (RSS after − RSS of the full refit) / the latter
  bool hasRss = false;     ///< the full refit's RSS was positive (the increase is defined)
  int bits = 0;            ///< mantissa bits kept
};

/// Reusable per thread (no allocation once warm).
class RowPruner {
 public:
  /// Prunes `p` (its n terms) with `slots` slots; `eliminate`: whether backward elimination may
  /// run (the illuminations resolve the window, CodePruningOptions::minResolvedFraction).
  void prune(const RowProblem& p, int slots, bool eliminate, const CodePruningOptions& opt, PrunedRow& out);

 private:
  double fit(const std::vector<int>& set, Eigen::VectorXd& w);
  double residual(const std::vector<int>& set, const Eigen::VectorXd& w) const;
  bool capsSlack(const std::vector<int>& set, const Eigen::VectorXd& w) const;
  void inverseOf(const std::vector<int>& set);  // Q_FF⁻¹ into inv_ (logical size invN_)
  void removeFromInverse(int j);
  bool roundingInvisible(const std::vector<std::pair<int, double>>& kept, int bits, double sigma2, int S) const;

  const RowProblem* p_ = nullptr;
  NnlsSolver nnls_;
  L1BallSolver l1_;
  Eigen::MatrixXd sub_, pad_, inv_, invSub_;
  int invN_ = 0;
  Eigen::LLT<Eigen::MatrixXd> llt_;
  Eigen::VectorXd col_;
  Eigen::VectorXd qsub_, qpad_, x_, xpad_, muv_, w_, wTry_;
  std::vector<int> set_, trial_;
  std::vector<double> mass0_, massSe_;
  mutable std::vector<double> sums_, roundDelta_, roundMass_;
  std::vector<double> massTry_;
  std::vector<int> count_, pos_;
  std::vector<std::pair<int, double>> kept_;
};

/// Writes a pruning's figures to `md`: `mean_terms` and the `pruned_*`, `weight_bits` keys.
void describePruning(Metadata& md, const CodePruningReport& report, const CodePruningOptions& opt);

}  // namespace vitrail::detail
