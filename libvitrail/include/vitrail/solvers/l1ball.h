// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Non-negative least squares on the l1 ball in Gram form: the per-pixel solver of the
/// sparse recoveries, eq. (10) (and so eq. (11), one solve per translated window), the coupled
/// colour variant eq. (12), and their Lagrangian, the non-negative lasso.
///
/// **Problems.** With \f$ A = D L_n \f$ (K×P in the paper's row convention), \f$ Q = A A^\top \f$
/// (K×K, positive semi-definite, rank ≤ P, so singular when K > P) and \f$ q = A\,Y[n,:]^\top \f$:
///  - eq. (10): \f$ \min_\alpha f(\alpha) = \tfrac12 \alpha^\top Q \alpha - q^\top \alpha \f$ s.t.
///    \f$ \alpha \ge 0,\ \textstyle\sum_k \alpha_k \le \mu \f$ (the capped simplex). f is the
///    residual \f$ \tfrac12 \|Y[n,:] - \alpha D L_n\|^2 \f$ less the constant \f$ \tfrac12\|Y[n,:]\|^2 \f$.
///    The paper writes the cap as "< μ"; the closed ball is meant (a minimiser must exist).
///  - eq. (12): α is G blocks of K/G (G = 3: \f$ \alpha_{n1}, \alpha_{n2}, \alpha_{n3} \f$), one cap
///    per block, \f$ \sum_{k \in g} \alpha_k \le \mu_g \f$. Q is then the Gram of the stacked
///    design \f$ [D L^r_n;\ D L^g_n;\ D L^b_n] \f$ (3K×P).
///  - the penalised form \f$ \min_{\alpha \ge 0} f(\alpha) + \lambda \sum_k \alpha_k \f$ (the
///    Lagrangian of (10); sklearn's `Lasso(positive=True)` at alpha = λ/P). It is the uncapped
///    problem with q replaced by q − λ1, and that is how it is solved.
///  μ = +∞ is plain NNLS (eq. 7 with the dictionary); μ = 0 forces α = 0.
///
/// **Method: a primal active-set method on the capped simplex (Lawson–Hanson generalised to the
/// caps).** Why: the solutions are sparse (s ≪ K non-zeros) and neighbouring pixels have
/// similar codes, so a method whose cost grows with s and that warm-starts from a support is
/// the right tool. The working set is the free set F (α_F > 0 allowed) and the set A of caps
/// held as equalities. Each step solves the equality-constrained subproblem on (F, A) as a
/// Newton step from the current feasible point,
/// \f[ Q_{FF}\, d + E\theta = -\nabla f_F,\qquad E^\top d = \mu_A - E^\top \alpha_F, \f]
/// (E: indicators of the capped blocks on F; θ ≥ 0 are the caps' multipliers), then moves as
/// far towards α + d as feasibility allows. A blocking variable leaves F, a blocking cap joins
/// A; at the subproblem's optimum a cap with θ < 0 leaves A, else the variable with the most
/// negative reduced gradient \f$ \nabla f_k + \theta_{g(k)} \f$ joins F. Each subproblem is
/// solved through \f$ H = Q_{FF} + \rho E E^\top \f$ and a Schur complement on θ (|A| ≤ G):
/// on the feasible set the added term is constant, so the solution is unchanged, but H is
/// positive definite whenever the subproblem is well posed, even when \f$ Q_{FF} \f$ is singular
/// (cross-block duplicates under grey natural light in eq. (12), or |F| > rank Q with a cap).
/// A joining variable never makes the subproblem singular in exact arithmetic (if its column
/// were dependent, its reduced gradient would be zero, not negative), so H's Cholesky factor
/// is grown one row at a time (O(s²)) and shrunk by Givens rotations (O(s²)).
/// Rank deficiency that rounding exposes is handled as the simplex method handles a
/// degenerate basis, not by a ridge: a joining column that is numerically dependent on F
/// (|F| = rank Q, near-duplicate atoms) is exchanged for a free variable along the null
/// direction, where f is linear with slope the reduced gradient; a cap whose removal would
/// leave a singular subproblem is released along that subproblem's null direction to the
/// first variable reaching zero. Two numerical details matter for the badly scaled cases
/// (both found by stress tests): θ is solved as a correction to the block mean of −∇f_F
/// (otherwise, when the cap dominates a tiny Q, d is a difference of two huge vectors), and a
/// variable that lands on zero within rounding of a step is put on its bound (exact zeros).
///
/// Cost after Q: O(s²) per step; ∇f_F follows each step in O(s) (the step solves
/// Q_FF d = −∇f_F − Eθ); a variable may join only at a subproblem optimum. Pricing (choosing
/// it) is partial: a short list of the most negative reduced gradients, re-priced in O(24·s),
/// and the full gradient $ Qlpha - q $ (O(K·s), from the s columns of F only) is formed
/// only when the list runs dry or weakens to 30% of the last full pricing's best, and always
/// before optimality is declared. Steps are about s + (drops) from zero, fewer from a
/// neighbour's code; full pricings about a third of that.
///
/// A homotopy in μ (LARS on the positive lasso path, as SPAMS' mode 0) would cost the same per
/// step but cannot warm-start from a neighbour's code and, with ill-conditioned natural light,
/// inherits the path's near-ties; the active-set method only ever needs the final support.
/// When the active-set method fails (iteration limit, support past `setMaxSupport`, a broken
/// factorisation) the solver falls back on accelerated projected gradient (FISTA with adaptive
/// restart and backtracking, exact projection onto the capped simplex) from the best point.
/// The fallback is slow (O(K·nnz) or O(Kν) per iteration) and is not expected to run: 4500
/// random degenerate problems (rank one plus 1e-9 noise, duplicates, zero atoms, data scaled
/// by 1e±6, warm starts) all end in `Success` without it.
///
/// **Certificates.** With \f$ g = \nabla f(\alpha) = Q\alpha - q \f$, weak duality for
/// \f$ \min_{\alpha \in C} \tfrac12\|A^\top\alpha - y\|^2 \f$ with the dual point u = residual gives
/// (equivalently the Frank–Wolfe gap \f$ \max_{s \in C} g^\top(\alpha - s) \f$, since
/// \f$ \min_{s \in C} g^\top s = -\mu \max(0, \max_k -g_k) \f$ on the capped simplex)
/// \f[ f(\alpha) - f^\star \le \text{gap}(\alpha) = \textstyle\sum_g \big[ g_g^\top \alpha_g +
///     \mu_g \max(0, \max_{k \in g} -g_k) \big], \f]
/// which vanishes exactly at the optimum (`dualityGap()`). For an uncapped block (μ_g = ∞,
/// NNLS, the penalised form) that bound is infinite unless g_g ≥ 0; there the solver reports
/// the same expression with \f$ \mu_g \f$ replaced by \f$ \|\alpha_g\|_1 \f$: the certified gap of the
/// capped problem of radius \f$ \|\alpha_g\|_1 \f$, which the NNLS / lasso solution also solves.
/// The KKT conditions, checked on the final point with a fresh gradient, are
/// \f$ \alpha \ge 0 \f$, caps held, θ_g ≥ 0 (θ_g = 0 for a slack cap), \f$ g_k + \theta_{g(k)} = 0 \f$
/// where α_k > 0 and ≥ 0 elsewhere (the caps' θ_g estimated as the centre of −g over the
/// block's support); `kktViolation()` is the worst violation relative to
/// \f$ \text{scale} = \max(\|q\|_\infty, \max_{k \in F} Q_{kk} \|\alpha\|_\infty) \f$ (its largest value over
/// the solve's iterates, so that it cannot shrink with α when q = 0) and a solve is
/// `Success` when it is at most the tolerance. `relativeGap()` is the gap over
/// scale·Σ_g radius_g; a KKT violation ε gives a gap of at most about 2ε·scale·Σ_g μ_g, so with
/// a cap far above the solution's mass the gap is the sharper statement. At cond(Q) ~ 1e18
/// (rank one plus 1e-9 noise) the default tolerance is at the limit of double precision.
///
/// **Two ways to give Q.** `compute(Q)` takes the K×K Gram. `setDictionary(D)` once, then
/// `computeWindow(G)` per window, never forms Q: it uses \f$ Q = (I_G \otimes D)\, G\, (I_G \otimes
/// D)^\top \f$ with G the window Gram \f$ L_n L_n^\top \f$ (ν×ν, or 3ν×3ν for eq. (12)) and forms a
/// column \f$ Q_{:,k} = D\,(G\, D_k^\top) \f$ (O(Gν² + Kν)) only when atom k joins, keeping the
/// columns in a cache that survives across solves of the same window (pixels and channels
/// that share a window share most of their support). Forming all of Q would cost K²ν per
/// window. The algorithm reads Q only through columns, so the two ways give bit-identical
/// results when Q is `factoredGram(D, G)` (same column kernel), and agree to rounding for any
/// other evaluation of \f$ D G D^\top \f$ (the FISTA fallback excepted, which multiplies by Q
/// through D and G in the factored mode).
///
/// Workspace (the factor, the column cache, the fallback's vectors) is allocated in
/// `compute()` / `setDictionary()` and by the setters that resize it; `computeWindow()` and
/// `solve()` allocate nothing. Numerical failure is a `SolverInfo`; misuse throws
/// `InvalidArgument`. One solver per thread.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "vitrail/solvers/dense.h"
#include "vitrail/solvers/status.h"

namespace vitrail {

class L1BallSolver {
 public:
  /// Columns of Q the factored mode forms in one product (a warm start's; see `productColumns`).
  static constexpr int kColumnBatch = 16;

  L1BallSolver() = default;
  explicit L1BallSolver(const Eigen::Ref<const Eigen::MatrixXd>& gram, int groups = 1) { compute(gram, groups); }

  /// Takes the Gram Q (K×K, symmetric positive semi-definite; copied) split into `groups`
  /// equal consecutive blocks (K divisible by groups; 1 for eq. (10), 3 for eq. (12)).
  L1BallSolver& compute(const Eigen::Ref<const Eigen::MatrixXd>& gram, int groups = 1);

  /// Factored mode, step 1: the dictionary D (K_d atoms × ν, the paper's row convention: atom
  /// k is row k; copied, once per recovery). The problem has K = groups·K_d variables, block g
  /// holding the codes of all atoms for colour g of eq. (12).
  L1BallSolver& setDictionary(const Eigen::Ref<const Eigen::MatrixXd>& dict, int groups = 1);
  /// Factored mode, step 2, per window: the window Gram \f$ G = L_n L_n^\top \f$ ((groups·ν)² with
  /// blocks \f$ G_{cc'} = L^c_n L^{c'\top}_n \f$). Copies G and empties the column cache; no allocation.
  L1BallSolver& computeWindow(const Eigen::Ref<const Eigen::MatrixXd>& windowGram);
  /// Factored mode: replaces atom a (0 ≤ a < K_d; its ν values) between solves, keeping the
  /// window and the column cache: row a of every cached column is recomputed (O(groups²ν² +
  /// cached·groups·ν)) and a's own columns are dropped. For working sets of atoms that grow one
  /// atom at a time (unused rows are zero atoms, which never join). Cached entries it rewrites
  /// are evaluated as (G D_aᵀ)·D_k rather than D_a·(G D_kᵀ): equal to rounding, not bit for bit.
  L1BallSolver& replaceAtom(int a, const double* values);
  /// The Q of the factored mode, formed column by column with the solver's own kernel (for
  /// tests and for callers who share one window among very many pixels).
  static Eigen::MatrixXd factoredGram(const Eigen::Ref<const Eigen::MatrixXd>& dict,
                                      const Eigen::Ref<const Eigen::MatrixXd>& windowGram, int groups = 1);

  /// Eq. (10) / (12) with the same cap μ ≥ 0 (+∞ allowed) on every block. If `warmStart`, alpha
  /// (e.g. a neighbouring pixel's code) is the starting point: it is clipped at zero, scaled
  /// into the caps, and its support is the starting free set; otherwise the solve starts from
  /// zero. On return alpha holds the solution: finite, non-negative, inside the caps.
  SolverInfo solve(const Eigen::Ref<const Eigen::VectorXd>& q, double mu, Eigen::Ref<Eigen::VectorXd> alpha,
                   bool warmStart = false);
  /// Same with one cap per block (mu has `groups()` entries).
  SolverInfo solve(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& mu,
                   Eigen::Ref<Eigen::VectorXd> alpha, bool warmStart = false);
  /// The penalised form \f$ \min_{\alpha \ge 0} f(\alpha) + \lambda \sum_k \alpha_k \f$, λ ≥ 0.
  SolverInfo solvePenalized(const Eigen::Ref<const Eigen::VectorXd>& q, double lambda,
                            Eigen::Ref<Eigen::VectorXd> alpha, bool warmStart = false);

  /// Relative KKT tolerance (default 1e-10; see the file comment for the scale).
  L1BallSolver& setTolerance(double tol) { tol_ = tol; return *this; }
  /// Active-set step limit per solve (default 0 = 4·maxSupport + 32).
  L1BallSolver& setMaxIterations(int iters) { maxIterations_ = iters; return *this; }
  /// Largest free set the active-set method may hold; sizes the factor's workspace. Default
  /// 0 = min(K, groups·ν + groups) in the factored mode (rank Q + caps bounds the support of
  /// an active-set solution) and min(K, 512) with an explicit Q. Resizes the workspace now.
  L1BallSolver& setMaxSupport(int n);
  /// Columns the factored mode keeps (default 0 = max(min(K, 256), maxSupport + 8 + kColumnBatch),
  /// at most K). Resizes now.
  L1BallSolver& setCacheColumns(int n);
  /// Partial pricing gives way to a full one when the list's best reduced gradient is weaker
  /// than this fraction of the last full pricing's best (default 0.3; 0: only when it runs dry).
  L1BallSolver& setRefreshRatio(double r) { refreshRatio_ = r; return *this; }
  /// Length of the pricing list (default 24): variables within the refresh ratio of the last
  /// full pricing's best, re-priced in O(length·|F|) before a full O(K·|F|) pass is made;
  /// 0 prices fully every time. Resizes now.
  L1BallSolver& setPricingCandidates(int n);
  /// FISTA iterations of the fallback (default 500; 0 disables it). Each costs a product with Q:
  /// O(K·nnz) with an explicit Q, O(Kν) factored.
  L1BallSolver& setFallbackIterations(int iters) { fallbackIterations_ = iters; return *this; }

  SolverInfo info() const { return info_; }
  /// Active-set steps (subproblem solves) of the last solve.
  int iterations() const { return iterations_; }
  /// Full pricings (O(K·|F|) gradient passes) of the last solve.
  int fullPricings() const { return fullPricings_; }
  /// Whether the last solve needed the FISTA fallback, and its iterations.
  bool usedFallback() const { return usedFallback_; }
  int fallbackIterationsDone() const { return fistaIterations_; }
  /// Worst KKT violation of the last solution, relative to scale (see the file comment).
  double kktViolation() const { return kkt_; }
  /// The scale that kktViolation() is relative to (see the file comment).
  double kktScale() const { return kktScale_; }
  /// Duality (Frank–Wolfe) gap of the last solution, absolute: f(α) − f* ≤ dualityGap().
  double dualityGap() const { return gap_; }
  /// dualityGap() / (scale · Σ_g radius_g).
  double relativeGap() const { return relGap_; }
  /// f(α) of the last solution: \f$ \tfrac12 \alpha^\top Q\alpha - q^\top\alpha \f$ (+ λΣα when penalised).
  double objectiveValue() const { return objective_; }
  /// Multipliers θ_g ≥ 0 of the caps at the last solution (0 for slack or uncapped blocks).
  const Eigen::VectorXd& capMultipliers() const { return thetaOut_; }
  /// Non-zeros of the last solution.
  int nonZeros() const { return nnz_; }
  /// Q columns formed since `computeWindow()` (factored mode; cache misses).
  long columnsFormed() const { return columnsFormed_; }

  int size() const { return K_; }
  int groups() const { return groups_; }
  bool factored() const { return factored_; }
  int maxSupport() const { return cap_; }

  /// Q restricted to variables `vars[0..n)`: out(a, b) = Q(vars[a], vars[b]), symmetric. In the
  /// factored mode from the column cache (a solution's support is cached after its solve;
  /// missing columns are formed). For callers that refit a solution on its support (recover_sparse's
  /// code pruning) without forming its design again.
  void gramBlock(const int* vars, int n, Eigen::MatrixXd& out);

  /// \f$ \tfrac12 \alpha^\top Q\alpha - q^\top\alpha \f$ for any α (allocates; not for inner loops).
  double objective(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& alpha) const;

 private:
  void allocate();
  void requireReady(const char* where) const;
  void formColumns(const int* ks, int n);
  void prefetchColumns(const int* ks, int n);
  SolverInfo solveImpl(const Eigen::Ref<const Eigen::VectorXd>& q, double lambda, const double* mu,
                       Eigen::Ref<Eigen::VectorXd> x, bool warm);
  int groupOf(int k) const { return k / blockSize_; }
  const double* column(int k);
  bool appendFree(int k);
  int exchange(int k, Eigen::Ref<Eigen::VectorXd> x);
  int degenerateDrop(int g, Eigen::Ref<Eigen::VectorXd> x);
  void removeFree(int p);
  bool refactor();
  void freeGradient(const Eigen::Ref<const Eigen::VectorXd>& x);
  void fullGradient(const Eigen::Ref<const Eigen::VectorXd>& x);
  void denseGradient(const Eigen::Ref<const Eigen::VectorXd>& x);
  bool newtonStep(const Eigen::Ref<const Eigen::VectorXd>& x);
  double scaleOf(const Eigen::Ref<const Eigen::VectorXd>& x);
  SolverInfo activeSet(Eigen::Ref<Eigen::VectorXd> x, bool warm);
  bool warmStart(Eigen::Ref<Eigen::VectorXd> x);
  void resetFreeSet();
  void setRho();
  void applyQ(const Eigen::VectorXd& v, Eigen::VectorXd& out);
  void project(const Eigen::VectorXd& v, Eigen::VectorXd& out);
  SolverInfo fista(Eigen::Ref<Eigen::VectorXd> x);
  void certify(Eigen::Ref<Eigen::VectorXd> x, bool fromFreeSet, bool gradientFresh);

  // Problem.
  bool factored_ = false, ready_ = false, windowSet_ = false, inputFinite_ = true, dictFinite_ = true,
       windowFinite_ = true;
  int K_ = 0, groups_ = 1, blockSize_ = 0, nu_ = 0, atoms_ = 0;
  Eigen::MatrixXd gram_;                 // explicit Q (compute mode)
  dense::RowPanels dict_;                // K_d × ν, row k atom k, in panels (factored mode)
  Eigen::MatrixXd dictT_;                // ν × K_d: column k is atom k
  Eigen::MatrixXd window_;               // (groups ν)² window Gram (factored mode)
  // Column cache (factored mode).
  Eigen::MatrixXd cache_;                // K × cacheCols
  std::vector<int> slotOf_, slotAtom_;
  std::vector<long> slotStamp_;
  long clock_ = 0, columnsFormed_ = 0;
  Eigen::VectorXd u_, v_;                // groups·ν scratch
  Eigen::MatrixXd batchOut_, batchW_;    // K × batch and groups·ν × batch: columns being formed
  // Active set.
  int cap_ = 0, cacheCols_ = 0, n_ = 0;
  Eigen::MatrixXd chol_;                 // cap × cap, factor of H = Q_FF + ρ E Eᵀ
  Eigen::MatrixXd z_;                    // cap × groups: H⁻¹ E
  Eigen::MatrixXd schur_;                // groups × groups
  std::vector<int> idx_, pos_, activeCaps_, cand_, cand2_;
  std::vector<const double*> colPtr_;          // columns of F, refreshed at each pricing
  int nCand_ = 0, pricing_ = 24;
  bool gFreeValid_ = true;
  double lastFullBest_ = 0, refreshRatio_ = 0.3;
  std::vector<char> excluded_, capActive_;
  Eigen::VectorXd gF_, d_, h_, qw_, g_, mu_, muIn_, theta_, thetaStep_, thetaOut_, sums_, dsums_, sRhs_, gmin_, gmax_;
  double rho_ = 0, qnorm_ = 0, scaleSeen_ = 0;
  int excludedCount_ = 0;
  // Fallback.
  Eigen::VectorXd fx_, fQx_, fy_, fQy_, fz_, fQz_, fgrad_, fkeep_, sortBuf_;
  // Options.
  double tol_ = 1e-10;
  int maxIterations_ = 0, maxSupport_ = 0, cacheColumnsOpt_ = 0, fallbackIterations_ = 500;
  // Outcome.
  SolverInfo info_ = SolverInfo::Success;
  int iterations_ = 0, fistaIterations_ = 0, nnz_ = 0, fullPricings_ = 0;
  bool usedFallback_ = false;
  double kkt_ = 0, gap_ = 0, relGap_ = 0, objective_ = 0, kktScale_ = 0;
};

/// What one solve of an `L1BallSolver` reported (its accessors right after the solve).
struct L1BallReport {
  SolverInfo info = SolverInfo::Success;
  int iterations = 0;
  int nonZeros = 0;
  bool fallback = false;
  int fallbackIterations = 0;
  double kktViolation = 0;
  double dualityGap = 0;
  double relativeGap = 0;
  double objective = 0;
};

/// The solutions of `solveColumns`: one column of `alpha`, one report and one column of cap
/// multipliers `theta` (groups × n) per column of q.
struct L1BallColumns {
  Eigen::MatrixXd alpha;
  Eigen::MatrixXd theta;
  std::vector<L1BallReport> reports;
};

/// Solves one problem per column of `q` (K × n) with one solver (its factor, and in the factored
/// mode its column cache, shared): eq. (10) / (12) with one cap per group (`mu`, `groups()`
/// entries, +∞ allowed), or with `mu` empty the penalised form at `lambda`. Column j starts from
/// `start` column j when given (K × n), else, with `chain`, from column j − 1's solution (the
/// codes of neighbouring problems are alike), else from zero.
/// \throw InvalidArgument for mismatched sizes, a negative cap or a negative λ.
L1BallColumns solveColumns(L1BallSolver& solver, const Eigen::Ref<const Eigen::MatrixXd>& q,
                           const Eigen::Ref<const Eigen::VectorXd>& mu, double lambda = 0.0,
                           const Eigen::MatrixXd* start = nullptr, bool chain = false);

/// The Gram form of a least-squares problem in design form, min ||A a − Y||² (A is P × K, one
/// problem per column of Y, P × n): Q = AᵀA (K × K) and q = AᵀY (K × n), what `compute` and
/// `solve` take (eq. 10 with the design matrix: column k of A is atom k's response).
struct GramForm {
  Eigen::MatrixXd Q;
  Eigen::MatrixXd q;
};
/// \throw InvalidArgument if A and Y have different numbers of rows.
GramForm gramForm(const Eigen::Ref<const Eigen::MatrixXd>& A, const Eigen::Ref<const Eigen::MatrixXd>& Y);

}  // namespace vitrail
