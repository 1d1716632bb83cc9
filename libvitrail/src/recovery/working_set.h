// SPDX-License-Identifier: Apache-2.0
// Eq. (10) / (11) / (12) on a working set of atoms, certified for the whole dictionary (column
// generation; internal to recover_sparse).
//
// Why: at K = 1024 a pixel's code has ~11 atoms and the ~20 pixels of one light window together
// use ~90, a third of them new from one window to the next along a row (measured on the
// Rose-window-scale problem of bench/bench_scale.py). The l1-ball solver's cost is dominated by
// K-long work: a column of Q (a K × ν product) for each atom that joins, the K-long pricing
// passes and q = D b itself. Restricted to a working set W (the atoms the neighbouring pixels
// use), all of it shrinks K/|W|-fold.
//
// Why it gives the same answer: the restricted problem's solution α_W is feasible for the whole
// problem, and optimal for it exactly when no atom outside W has a reduced gradient below the
// tolerance. One product with the whole dictionary, g = (I ⊗ D)(G u − b) with u = (I ⊗ D_W)ᵀ α_W,
// checks that; violators join W (the most violating first) and the pixel is solved again from
// its solution, until none is left. The reported KKT violation is the worst over the whole
// dictionary, relative to the whole problem's scale, so a solve is `Success` on the same terms
// as a solve over all K atoms.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "vitrail/solvers/dense.h"
#include "vitrail/solvers/l1ball.h"

namespace vitrail::detail {

class AtomWorkingSet {
 public:
  /// design: K_s × ν_s (row j = design atom j), the same row-major in `byRow` (K_s · ν_s
  /// doubles: one atom's cells contiguous; the checks) and in `RowPanelsF` form (their float
  /// screen), all shared by the sets of every thread and outliving the object; `groups` slots
  /// (eq. 12: 3). `capacity`: atoms the set holds.
  void init(const Eigen::MatrixXd& design, const double* byRow, const dense::RowPanelsF& screen, int groups,
            double tolerance, int capacity);

  /// Empties the set (a new row of windows: results must not depend on what was solved before).
  void clear();
  /// A new window: its Gram ((groups ν_s)², must outlive the solves). The set carries over from
  /// the previous window; if it outgrew the capacity it restarts from the atoms the previous
  /// window's codes used.
  void beginWindow(const Eigen::MatrixXd& gram);
  /// The Gram for the next solves without starting a window (a pixel with missing frames).
  void setGram(const Eigen::MatrixXd& gram);

  /// One pixel: b = L_n y per slot (groups·ν_s), caps mu (groups), alpha (groups·K_s) the start
  /// (if warm) and the solution. Same contract as L1BallSolver::solve over the whole design.
  SolverInfo solve(const Eigen::VectorXd& b, const Eigen::VectorXd& mu, Eigen::VectorXd& alpha, bool warm);

  /// Q of the last solve's problem restricted to `terms` (slot, design atom), each in the set
  /// (every atom of the last solution is): from the restricted solver's column cache.
  void supportGram(const std::vector<std::pair<int, int>>& terms, Eigen::MatrixXd& Q);

  /// Of the last solve: the positions in alpha (slot · K_s + design atom) of its non-zero
  /// weights, ascending — the callers' per-row work without K_s-long scans.
  const std::vector<int>& support() const { return support_; }
  /// Of the last solve, over the whole dictionary.
  double kktViolation() const { return kkt_; }
  bool usedFallback() const { return fallback_; }
  /// Totals since init: restricted solves, dictionary checks, atoms added.
  long restrictedSolves() const { return restricted_; }
  long atomsAdded() const { return added_; }

 private:
  bool add(int k);
  void rebuild(const std::vector<int>& keep);
  void supportOf(const Eigen::VectorXd& alpha);  // keep_ = the atoms alpha uses (any slot)
  void sync();

  const Eigen::MatrixXd* design_ = nullptr;
  const double* byRow_ = nullptr;              // the whole design row-major (u, the checks)
  const dense::RowPanelsF* screen_ = nullptr;  // and in float, for their screen
  int K_ = 0, nu_ = 0, S_ = 1, capacity_ = 0;
  double tol_ = 1e-8;
  std::vector<int> atoms_, slotOf_;  // W: solver row → design atom; design atom → row or −1
  std::vector<int> used_;            // atoms the current window's codes use (the next restart)
  std::vector<char> inUsed_;
  const Eigen::MatrixXd* gram_ = nullptr;
  bool dirty_ = true;        // rows changed in bulk: the solver needs its dictionary and window again
  bool windowed_ = false;    // the solver has the current window
  L1BallSolver solver_;      // over `capacity_` rows: W's atoms, then zero atoms (they never join)
  Eigen::MatrixXd sub_;      // capacity × ν_s, the solver's dictionary
  Eigen::VectorXd qW_, aW_, u_, v_, row_;
  std::vector<float> gf_, vf_;  // the screen's reduced gradients, and v in float, per slot
  std::vector<int> keep_, vars_, support_;
  std::vector<std::pair<double, int>> violators_;
  double kkt_ = 0;
  bool fallback_ = false;
  long restricted_ = 0, added_ = 0;
};

}  // namespace vitrail::detail
