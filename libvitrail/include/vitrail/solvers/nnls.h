// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Exact non-negative least squares in Gram form, the per-pixel solver of eq. (7).
///
/// Solves \f$ \min_{x \ge 0} \tfrac12 x^\top G x - b^\top x \f$, which is
/// \f$ \min_{\tau \ge 0} \| y - \tau L_n \|_2^2 / 2 \f$ with \f$ G = L_n L_n^\top \f$ and
/// \f$ b = L_n y^\top \f$. G is formed once per distinct window and shared by every camera pixel
/// and channel that sees it (DESIGN.md, Hints), so the solver takes G in `compute()` and one
/// right-hand side per `solve()`.
///
/// Method: a primal–dual active-set iteration (Hintermüller, Ito & Kunisch 2002), warm-started
/// from a guessed free set, which usually settles in two or three factorisations of the free
/// block; if it cycles or a factorisation breaks down it hands over to Lawson–Hanson, which
/// always terminates. The answer satisfies the KKT conditions
/// \f$ x \ge 0,\ g = Gx - b \ge -\epsilon,\ |g_i| \le \epsilon \text{ where } x_i > 0 \f$ with
/// \f$ \epsilon = \text{tol} \cdot \max(\|b\|_\infty, \max_i G_{ii} \|x\|_\infty) \f$.
/// Workspace is allocated in `compute()`; `solve()` allocates nothing.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "vitrail/solvers/dense.h"
#include "vitrail/solvers/status.h"

namespace vitrail {

class NnlsSolver {
 public:
  NnlsSolver() = default;
  explicit NnlsSolver(const Eigen::Ref<const Eigen::MatrixXd>& gram) { compute(gram); }

  /// Takes the (symmetric positive semi-definite) Gram matrix G and sizes the workspace.
  NnlsSolver& compute(const Eigen::Ref<const Eigen::MatrixXd>& gram);

  /// Solves for one right-hand side b. If `warmStart`, the x passed in (non-negative, e.g. a
  /// neighbouring pixel's solution) gives the starting free set {i : x_i > 0}; otherwise the
  /// sweep starts from every variable free (Lawson–Hanson from zero). On return x holds the
  /// solution (always finite and non-negative).
  SolverInfo solve(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x,
                   bool warmStart = false);

  /// Relative KKT tolerance (default 1e-10).
  NnlsSolver& setTolerance(double tol) { tol_ = tol; return *this; }
  /// Lawson–Hanson outer iteration limit (default 0 = 3 n).
  NnlsSolver& setMaxIterations(int iters) { maxIterations_ = iters; return *this; }
  /// Relative ridge added to the free block's diagonal before factorising (default 1e-13; takes effect at the next compute()):
  /// keeps rank-deficient G (P ≤ ν) factorisable at no visible cost to the objective.
  NnlsSolver& setRidge(double ridge) { ridge_ = ridge; return *this; }
  /// Whether to try the primal–dual active-set sweep first (default true). Turn it off for
  /// rank-deficient G (P ≤ ν): Lawson–Hanson from zero (warm starts are then ignored) gives
  /// a basic minimiser (at most rank(G) non-zeros) rather than a ridge-flavoured dense one.
  NnlsSolver& setPrimalDual(bool on) { primalDual_ = on; return *this; }

  SolverInfo info() const { return info_; }
  /// Free-set solves done by the last solve (sweeps plus Lawson–Hanson steps).
  int iterations() const { return iterations_; }
  /// Whether the last solve needed the Lawson–Hanson fallback.
  bool usedFallback() const { return fallback_; }
  /// Largest KKT violation of the last solve, relative to the problem's scale.
  double kktViolation() const { return kkt_; }
  int size() const { return int(gram_.rows()); }
  const Eigen::MatrixXd& gram() const { return gram_; }

  /// \f$ \tfrac12 x^\top G x - b^\top x \f$ (add \f$ \tfrac12 \|y\|^2 \f$ for the residual).
  double objective(const Eigen::Ref<const Eigen::VectorXd>& b, const Eigen::Ref<const Eigen::VectorXd>& x) const;

 private:
  bool solveFree(const Eigen::Ref<const Eigen::VectorXd>& b);  // z_F = G_FF^{-1} b_F, z_B = 0
  bool unconstrained(const Eigen::Ref<const Eigen::VectorXd>& b);  // z = G^{-1} b
  void gradient(const Eigen::Ref<const Eigen::VectorXd>& b, const Eigen::VectorXd& x);
  bool primalDual(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x);
  SolverInfo lawsonHanson(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x);
  double kktError(const Eigen::Ref<const Eigen::VectorXd>& b, const Eigen::Ref<const Eigen::VectorXd>& x);

  Eigen::MatrixXd gram_;
  dense::ActiveCholesky chol_;  // factor of the free block, updated as the free set changes
  std::vector<char> inSet_;
  Eigen::MatrixXd full_;  // Cholesky factor of the whole G, made on the first cold solve
  enum class FullFactor { NotYet, Ready, Singular } fullFactor_ = FullFactor::NotYet;
  double ridgeAbs_ = 0;
  Eigen::VectorXd z_, grad_, xw_, rhs_;
  std::vector<char> free_, newFree_, excluded_;
  double maxDiag_ = 0;
  double tol_ = 1e-10, ridge_ = 1e-13;
  int maxIterations_ = 0;
  bool primalDual_ = true;
  SolverInfo info_ = SolverInfo::Success;
  int iterations_ = 0;
  bool fallback_ = false;
  double kkt_ = 0;
};

}  // namespace vitrail
