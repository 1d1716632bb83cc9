// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Exact non-negative least squares in Gram form, the per-pixel solver of eq. (7).
///
/// Solves \f$ \min_{x \ge 0} \tfrac12 x^\top G x - b^\top x \f$, which is
/// \f$ \min_{\tau \ge 0} \| y - \tau L_n \|_2^2 / 2 \f$ with \f$ G = L_n L_n^\top \f$ and
/// \f$ b = L_n y^\top \f$. G is formed once per distinct window and shared by every camera pixel
/// and channel that sees it (docs/method.md, "Eq. (7): per-pixel non-negative least squares"),
/// so the solver takes G in `compute()` and one right-hand side per `solve()`.
///
/// Method: a primal–dual active-set iteration (Hintermüller, Ito & Kunisch 2002), warm-started
/// from a guessed free set, which usually settles in two or three factorisations of the free
/// block; if it cycles or a factorisation breaks down it hands over to Lawson–Hanson, which
/// always terminates. Every answer is then checked against the KKT conditions (below); one
/// that misses them — typically an ill-conditioned window, cond(L_n) 1e6–1e10 under natural
/// light, whose free block is nearly singular — is polished: nearly dependent columns are
/// admitted (the ridge keeps their pivots positive), every free-set solve gets iterative
/// refinement against G itself (residuals in extended precision), and the sweep and then
/// Lawson–Hanson run again from the best point. Well-conditioned problems never take that path.
///
/// Warm starts pick their method per Gram: the first kProbes warm solves after `compute()` run
/// the sweep; if one does not settle, or most needed more than kSlowSweeps sweeps, the Gram's
/// other warm solves run Lawson–Hanson from the warm point instead, which changes one variable a
/// step. A warm sweep that does not settle also hands over to Lawson–Hanson from the warm point
/// (from zero only for a cold start or with the sweep off, where G may be rank-deficient). Under
/// natural light (ill-conditioned windows, small supports that differ between neighbours) the
/// sweep takes ~9 expensive sweeps and cycles on 5 % of the pixels, Lawson–Hanson ~22 cheap steps:
/// half the time; under Gaussian patterns the sweep settles in ~4 and keeps the job (measured in
/// docs/decisions.md, "NNLS warm starts"). Both reach the same certified minimiser; the choice
/// depends only on the Gram's own solves (or, with setShareWarmPath, on those since the last
/// resetWarmPath), so results never depend on threads or schedule.
///
/// Convergence measure (`kktViolation()`), with \f$ g = Gx - b \f$ and
/// \f$ s = \max(\|b\|_\infty,\ \max_i G_{ii}\, \|x\|_\infty) \f$ (both terms of g's size: for
/// PSD G, \f$ |(Gx)_i| \le \max_i G_{ii} \|x\|_1 \f$):
/// \f[ \text{kkt}(x) = \frac1s \max\Big( \max_{x_i > 0} |g_i|,\ \max_{x_i = 0} \max(0, -g_i) \Big), \f]
/// x ≥ 0 always holding exactly. `solve()` returns Success if and only if kkt(x) ≤ tol. Otherwise
/// x is the feasible point of smallest kkt seen, kktViolation() says how far it is, and the
/// status is NoConvergence (iteration limit, or no breakdown to blame) or NumericalIssue (a
/// free block could not be factorised even with the ridge). A tolerance below what the
/// gradient's own rounding allows (a few n ε) cannot be met and is reported as such.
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

  /// Relative KKT tolerance of Success (default 1e-10; the measure is kkt(x) above).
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
  /// Keep the warm path chosen on one Gram (see the file comment) for the Grams that follow,
  /// until `resetWarmPath()` (default false: every `compute()` probes again). For a caller whose
  /// neighbouring windows are alike, e.g. one row of windows (reset at each row, so that the
  /// choice still depends only on that row's solves).
  NnlsSolver& setShareWarmPath(bool on) { shareWarmPath_ = on; return *this; }
  /// Probe again at the next warm solve.
  void resetWarmPath() { warmPath_ = WarmPath::Probe, probes_ = slowProbes_ = 0; }

  SolverInfo info() const { return info_; }
  /// Free-set solves done by the last solve (sweeps plus Lawson–Hanson steps).
  int iterations() const { return iterations_; }
  /// Whether the last solve needed the Lawson–Hanson fallback (or the sweep's answer missed
  /// the tolerance).
  bool usedFallback() const { return fallback_; }
  /// Whether the last solve ran Lawson–Hanson from its warm start (see the file comment).
  bool usedWarmLawsonHanson() const { return warmLawsonHanson_; }
  /// Whether the last solve needed the polishing stage (refined solves, see above).
  bool polished() const { return polished_; }
  /// kkt(x) of the last solve's answer (see above): ≤ tolerance exactly when it returned Success.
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
  void refineFree(const Eigen::Ref<const Eigen::VectorXd>& b);  // iterative refinement of rhs_ (set order)
  // kkt(x) ≤ tol? Otherwise remembers x in best_ if it is the best point so far (kkt_).
  bool accept(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x);

  // Pivot threshold (relative) of the free-block factor when nearly dependent columns are
  // admitted: below the ridge's 1e-13, above the pivot's own rounding (~n ε for n ≤ 100s).
  static constexpr double kPrecisePivot = 1e-14;
  static constexpr int kRefineSteps = 3;
  // A warm sweep that needs more sweeps than this hands the Gram's next warm solves to
  // Lawson–Hanson from the warm point (see the file comment).
  static constexpr int kSlowSweeps = 6, kProbes = 3;

  Eigen::MatrixXd gram_;
  dense::ActiveCholesky chol_;  // factor of the free block, updated as the free set changes
  std::vector<char> inSet_;
  Eigen::MatrixXd full_;  // Cholesky factor of the whole G, made on the first cold solve
  enum class FullFactor { NotYet, Ready, Singular } fullFactor_ = FullFactor::NotYet;
  double ridgeAbs_ = 0;
  Eigen::VectorXd z_, grad_, xw_, rhs_, best_, res_;
  std::vector<long double> acc_;  // refinement residual, accumulated in extended precision
  std::vector<char> free_, newFree_, excluded_;
  double maxDiag_ = 0;
  double tol_ = 1e-10, ridge_ = 1e-13;
  int maxIterations_ = 0;
  bool primalDual_ = true;
  SolverInfo info_ = SolverInfo::Success;
  int iterations_ = 0;
  bool fallback_ = false, polished_ = false;
  bool refine_ = false, breakdown_ = false;
  bool warmLawsonHanson_ = false;  // the last solve's path
  enum class WarmPath { Probe, Sweep, LawsonHanson } warmPath_ = WarmPath::Probe;  // per Gram
  int probes_ = 0, slowProbes_ = 0;
  bool shareWarmPath_ = false;
  double pivotTol_ = dense::ActiveCholesky::kDependent;
  double kkt_ = 0;
};

}  // namespace vitrail
