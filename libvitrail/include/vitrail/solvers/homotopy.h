// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Non-negative Lasso homotopy (positive LARS) in Gram form: the coding step of Algorithm 1.
///
/// Algorithm 1 codes each training vector b as
/// \f$ \alpha = \arg\min \|\alpha\|_1 \ \text{s.t.}\ \|b - \alpha D\|_2 \le \epsilon,\ \alpha \ge 0 \f$.
/// That problem is the positive Lasso
/// \f$ \min_{\alpha \ge 0} \tfrac12 \|b - \alpha D\|_2^2 + \lambda \|\alpha\|_1 \f$ at the λ where the
/// residual reaches ε (the residual grows monotonically with λ). The solver follows the
/// piecewise-linear solution path from \f$ \lambda_0 = \max_k (D b^\top)_k \f$ (where α = 0) down
/// towards 0 — atoms join when their correlation reaches λ and leave when their coefficient
/// reaches 0 — and stops at the first of:
///  - the residual reaches ε (`setEpsilon`; the step to it is solved in closed form),
///  - λ reaches a floor (`setLambda`; the penalised problem at that λ),
///  - the next join would exceed a number of non-zeros (`setMaxNonZeros`; the solution at that
///    breakpoint),
///  - the path ends (λ = 0 or no atom can join: the non-negative least-squares fit on the path).
/// At every stop the result is the exact positive-Lasso solution at the final λ = `lambda()`:
/// with \f$ c = q - Q\alpha \f$, \f$ c_k = \lambda \f$ where \f$ \alpha_k > 0 \f$ and
/// \f$ c_k \le \lambda \f$ elsewhere.
///
/// Gram form: the solver sees only \f$ Q = D D^\top \f$ (K×K, shared by every vector of a batch,
/// given to `compute()`), \f$ q = D b^\top \f$ (K) and \f$ \|b\|^2 \f$. The active block
/// \f$ Q_{AA} \f$ is factorised incrementally (`cholesky_update.h`); an atom numerically dependent
/// on the active ones (duplicates, or |A| = rank Q) is skipped for the rest of that solve.
/// Workspace is sized in `compute()`; `solve()` allocates nothing.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "vitrail/solvers/status.h"

namespace vitrail {

class HomotopySolver {
 public:
  /// Why the last solve stopped.
  enum class Stop {
    Zero,         ///< α = 0 is already the answer (ε ≥ ||b||, λ floor ≥ λ₀, or no positive correlation)
    Epsilon,      ///< the residual reached ε
    Lambda,       ///< λ reached the floor set by `setLambda`
    MaxNonZeros,  ///< the next atom to join would exceed `setMaxNonZeros`
    PathEnd,      ///< λ reached 0 or no atom could join: the path's end
    MaxSteps,     ///< the step limit was hit (info() is NoConvergence)
  };

  HomotopySolver() = default;
  explicit HomotopySolver(const Eigen::Ref<const Eigen::MatrixXd>& gram) { compute(gram); }

  /// Takes \f$ Q = D D^\top \f$ (symmetric positive semi-definite, K×K) and sizes the workspace
  /// for `maxNonZeros()` active atoms (K if unlimited).
  HomotopySolver& compute(const Eigen::Ref<const Eigen::MatrixXd>& gram);
  /// Same, but uses `gram` in place instead of copying it — for one Q shared by the solvers of
  /// every thread over a batch. `gram` must outlive the solves and stay unchanged during them.
  HomotopySolver& computeShared(const Eigen::MatrixXd& gram);

  /// Solves for one right-hand side: `q` = \f$ D b^\top \f$, `bb` = \f$ \|b\|_2^2 \f$ (needed only for
  /// the ε stop and `residual()`; pass 0 otherwise). The solution is left in `activeSet()` /
  /// `activeValues()`.
  SolverInfo solve(const Eigen::Ref<const Eigen::VectorXd>& q, double bb);
  /// Same, and writes the dense solution (length K, non-negative) to x.
  SolverInfo solve(const Eigen::Ref<const Eigen::VectorXd>& q, double bb, Eigen::Ref<Eigen::VectorXd> x);

  /// Residual bound ε ≥ 0 on \f$ \|b - \alpha D\|_2 \f$ (absolute; 0 = off, the default).
  HomotopySolver& setEpsilon(double eps) { epsilon_ = eps; return *this; }
  /// Floor λ_min ≥ 0 of the path (0, the default, follows it to the end).
  HomotopySolver& setLambda(double lambda) { lambdaMin_ = lambda; return *this; }
  /// Largest number of non-zeros (0 = unlimited, the default). Raising it past the workspace
  /// sized by `compute()` resizes the workspace here, never in `solve()`.
  HomotopySolver& setMaxNonZeros(int n);
  /// Path steps (joins + drops) allowed per solve (0, the default, = 4·capacity + 16).
  HomotopySolver& setMaxSteps(int n) { maxSteps_ = n; return *this; }

  SolverInfo info() const { return info_; }
  Stop stop() const { return stop_; }
  /// λ at the end of the path followed (the positive-Lasso parameter the solution is exact for).
  double lambda() const { return lambda_; }
  /// \f$ \|b - \alpha D\|_2 \f$ of the solution (from `bb`; exact to rounding).
  double residual() const { return residual_; }
  /// Joins and drops of the last solve.
  int steps() const { return steps_; }
  /// Atoms skipped in the last solve: zero atoms, and atoms dependent on the active set.
  int skipped() const { return skipped_; }
  int nonZeros() const { return active_; }
  /// Indices of the non-zeros of the last solution (in the order they joined, up to drops).
  const int* activeSet() const { return act_.data(); }
  /// Their values (> 0), aligned with `activeSet()`.
  const double* activeValues() const { return alpha_.data(); }
  int size() const { return int(gram().rows()); }
  const Eigen::MatrixXd& gram() const { return shared_ ? *shared_ : own_; }

  /// Largest violation of the positive-Lasso optimality conditions at `lambda()` for the last
  /// solution and right-hand side q, relative to max(λ, ||q||∞). Recomputes c = q − Qα (O(K·|A|)).
  double kktViolation(const Eigen::Ref<const Eigen::VectorXd>& q) const;

 private:
  HomotopySolver& prepare();
  void reserve(int capacity);
  void removeActive(int pos);
  void directionCorrelations(int k);
  double joinStep(double lambda, int* which) const;

  Eigen::MatrixXd own_;                      // Q, when copied by compute()
  const Eigen::MatrixXd* shared_ = nullptr;  // Q, when shared (computeShared)
  Eigen::VectorXd c_, a_;             // correlations q − Qα, and direction Q[:,A] w
  std::vector<double> chol_;          // capacity × capacity, column-major factor of Q_AA
  std::vector<double> w_, alpha_, tmp_;
  std::vector<int> act_, skippedList_, zeroAtoms_;
  std::vector<char> state_;           // 0 inactive, 1 active, 2 skipped for this solve
  int capacity_ = 0, active_ = 0;
  double epsilon_ = 0, lambdaMin_ = 0;
  int maxNonZeros_ = 0, maxSteps_ = 0;
  SolverInfo info_ = SolverInfo::Success;
  Stop stop_ = Stop::Zero;
  double lambda_ = 0, residual_ = 0;
  int steps_ = 0, skipped_ = 0;
};

inline const char* toString(HomotopySolver::Stop s) {
  switch (s) {
    case HomotopySolver::Stop::Zero: return "zero";
    case HomotopySolver::Stop::Epsilon: return "epsilon";
    case HomotopySolver::Stop::Lambda: return "lambda";
    case HomotopySolver::Stop::MaxNonZeros: return "max-nonzeros";
    case HomotopySolver::Stop::PathEnd: return "path-end";
    case HomotopySolver::Stop::MaxSteps: return "max-steps";
  }
  return "unknown";
}

}  // namespace vitrail
