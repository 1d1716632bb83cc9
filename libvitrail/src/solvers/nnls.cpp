// SPDX-License-Identifier: Apache-2.0
#include "vitrail/solvers/nnls.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "vitrail/model/error.h"
#include "vitrail/solvers/dense.h"

namespace vitrail {

NnlsSolver& NnlsSolver::compute(const Eigen::Ref<const Eigen::MatrixXd>& gram) {
  require(gram.rows() == gram.cols(), "NnlsSolver: Gram matrix must be square, got ", gram.rows(), "x",
          gram.cols());
  const int n = int(gram.rows());
  gram_ = gram;
  inSet_.assign(n, 0);
  z_.resize(n);
  grad_.resize(n);
  xw_.resize(n);
  rhs_.resize(n);
  free_.assign(n, 0);
  newFree_.assign(n, 0);
  excluded_.assign(n, 0);
  full_.resize(n, n);  // sized here so that the first cold solve does not allocate it
  best_.resize(n);
  res_.resize(n);
  acc_.assign(n, 0.0L);
  maxDiag_ = 0;
  for (int i = 0; i < n; ++i) maxDiag_ = std::max(maxDiag_, std::abs(gram_(i, i)));
  ridgeAbs_ = ridge_ * (maxDiag_ > 0 ? maxDiag_ : 1.0);
  fullFactor_ = FullFactor::NotYet;
  if (!shareWarmPath_) resetWarmPath();
  chol_.reset(gram_.data(), n, n, ridgeAbs_);  // sizes the factor's storage (solve() re-points it)
  return *this;
}

double NnlsSolver::objective(const Eigen::Ref<const Eigen::VectorXd>& b,
                             const Eigen::Ref<const Eigen::VectorXd>& x) const {
  return 0.5 * x.dot(gram_ * x) - b.dot(x);
}

bool NnlsSolver::solveFree(const Eigen::Ref<const Eigen::VectorXd>& b) {
  // Bring the factor in line with free_: drop leavers (from the back, where removal is
  // cheapest), then append newcomers. Each change is O(k²) instead of an O(k³) refactorisation.
  const int n = size();
  for (int i = 0; i < n; ++i) inSet_[i] = 0;
  int leaving = 0;
  for (int p = 0; p < chol_.size(); ++p) {
    inSet_[chol_.index(p)] = 1;
    leaving += !free_[chol_.index(p)];
  }
  if (leaving > 8) {
    // Many leavers: refactorising the survivors is cheaper than that many downdates.
    chol_.reset(gram_.data(), n, n, ridgeAbs_);
    for (int i = 0; i < n; ++i) inSet_[i] = 0;
  } else {
    for (int p = chol_.size() - 1; p >= 0; --p)
      if (!free_[chol_.index(p)]) inSet_[chol_.index(p)] = 0, chol_.remove(p);
  }
  for (int i = 0; i < n; ++i)
    if (free_[i] && !inSet_[i] && !chol_.add(i, pivotTol_)) {
      breakdown_ = true;
      return false;
    }
  ++iterations_;
  const int k = chol_.size();
  for (int p = 0; p < k; ++p) rhs_[p] = b[chol_.index(p)];
  chol_.solve(rhs_.data());
  if (refine_) refineFree(b);
  z_.setZero();
  for (int p = 0; p < k; ++p) z_[chol_.index(p)] = rhs_[p];
  return true;
}

void NnlsSolver::refineFree(const Eigen::Ref<const Eigen::VectorXd>& b) {
  // Iterative refinement of z_F against G_FF itself (not the ridged factor): the residual is
  // accumulated in extended precision, the correction solved with the factor. On a nearly
  // singular free block this removes the ridge's bias and the factor's rounding from the
  // gradient on F, which is what the KKT test measures.
  const int n = size(), k = chol_.size();
  const double target = 0.01 * tol_ * std::max(b.lpNorm<Eigen::Infinity>(), 1e-300);
  for (int step = 0; step < kRefineSteps; ++step) {
    for (int p = 0; p < k; ++p) acc_[p] = b[chol_.index(p)];
    for (int q = 0; q < k; ++q) {
      const double* col = gram_.data() + std::size_t(chol_.index(q)) * n;
      const long double zq = rhs_[q];
      for (int p = 0; p < k; ++p) acc_[p] -= (long double)col[chol_.index(p)] * zq;
    }
    double worst = 0;
    for (int p = 0; p < k; ++p) {
      res_[p] = double(acc_[p]);
      worst = std::max(worst, std::abs(res_[p]));
    }
    if (!(worst > target)) return;
    chol_.solve(res_.data());
    for (int p = 0; p < k; ++p) rhs_[p] += res_[p];
  }
}

bool NnlsSolver::unconstrained(const Eigen::Ref<const Eigen::VectorXd>& b) {
  const int n = size();
  if (fullFactor_ == FullFactor::NotYet) {
    full_ = gram_;
    for (int i = 0; i < n; ++i) full_(i, i) += ridgeAbs_;
    fullFactor_ = dense::choleskyInPlace(full_.data(), n, n) ? FullFactor::Ready : FullFactor::Singular;
  }
  if (fullFactor_ != FullFactor::Ready) return false;
  z_ = b;
  dense::choleskySolveInPlace(full_.data(), n, n, z_.data());
  ++iterations_;
  return true;
}

void NnlsSolver::gradient(const Eigen::Ref<const Eigen::VectorXd>& b, const Eigen::VectorXd& x) {
  const int n = size();
  grad_ = -b;
  for (int j = 0; j < n; ++j) {
    const double xj = x[j];
    if (xj == 0.0) continue;
    const double* col = gram_.data() + std::size_t(j) * n;
    for (int i = 0; i < n; ++i) grad_[i] += col[i] * xj;
  }
}

double NnlsSolver::kktError(const Eigen::Ref<const Eigen::VectorXd>& b, const Eigen::Ref<const Eigen::VectorXd>& x) {
  xw_ = x;
  gradient(b, xw_);
  const double scale = std::max({b.lpNorm<Eigen::Infinity>(), maxDiag_ * x.lpNorm<Eigen::Infinity>(), 1e-300});
  double worst = 0;
  for (int i = 0; i < size(); ++i) {
    const double v = x[i] > 0 ? std::abs(grad_[i]) : std::max(0.0, -grad_[i]);
    worst = std::max(worst, v);
  }
  return worst / scale;
}

bool NnlsSolver::primalDual(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x) {
  const int n = size();
  const double gtol = tol_ * std::max(b.lpNorm<Eigen::Infinity>(), 1e-300);
  // Cycling is rare but possible on ill-conditioned G; a handful of sweeps decides.
  const int maxSweeps = 12;
  for (int sweep = 0; sweep < maxSweeps; ++sweep) {
    if (!solveFree(b)) return false;
    xw_ = z_;
    gradient(b, xw_);
    bool changed = false;
    for (int i = 0; i < n; ++i) {
      // Complementarity update: free variables that went non-positive become bound; bound
      // variables whose multiplier (the gradient) is negative become free.
      const bool f = free_[i] ? z_[i] > 0 : grad_[i] < -gtol;
      newFree_[i] = f;
      changed |= (f != bool(free_[i]));
    }
    if (!changed) {
      x = z_;
      return true;
    }
    std::swap(free_, newFree_);
  }
  return false;
}

SolverInfo NnlsSolver::lawsonHanson(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x) {
  const int n = size();
  const double gtol = tol_ * std::max(b.lpNorm<Eigen::Infinity>(), 1e-300);
  bool anyFree = false;
  for (int i = 0; i < n; ++i) {
    if (!(x[i] > 0)) x[i] = 0;
    free_[i] = x[i] > 0;
    anyFree |= bool(free_[i]);
    excluded_[i] = 0;
  }
  // A warm start point is feasible but not optimal on its free set: settle it first.
  bool settleOnly = anyFree;
  const int maxOuter = maxIterations_ > 0 ? maxIterations_ : 3 * n + 10;
  for (int outer = 0; outer < maxOuter; ++outer) {
    int t = -1;
    if (!settleOnly) {
      xw_ = x;
      gradient(b, xw_);
      double best = gtol;
      for (int i = 0; i < n; ++i)
        if (!free_[i] && !excluded_[i] && -grad_[i] > best) best = -grad_[i], t = i;
      if (t < 0) return SolverInfo::Success;  // terminated: solve() still checks the KKT conditions
      free_[t] = 1;
    }
    settleOnly = false;
    for (int inner = 0; inner <= n; ++inner) {
      if (!solveFree(b)) {
        if (t < 0) return SolverInfo::NumericalIssue;
        free_[t] = 0;
        excluded_[t] = 1;  // its column is numerically dependent on the free ones
        break;
      }
      if (inner == 0 && t >= 0 && !(z_[t] > 0)) {
        // Rounding made the entering variable non-positive: it cannot improve; skip it.
        free_[t] = 0;
        excluded_[t] = 1;
        break;
      }
      double alpha = 1.0;
      int blocking = -1;
      for (int i = 0; i < n; ++i)
        if (free_[i] && !(z_[i] > 0)) {
          const double denom = x[i] - z_[i];  // > 0 since x_i > 0 >= z_i
          const double a = denom > 0 ? x[i] / denom : 0.0;
          if (blocking < 0 || a < alpha) alpha = a, blocking = i;
        }
      if (blocking < 0) {
        x = z_;
        break;
      }
      alpha = std::clamp(alpha, 0.0, 1.0);
      for (int i = 0; i < n; ++i) {
        if (!free_[i]) continue;
        x[i] += alpha * (z_[i] - x[i]);
        if (i == blocking || !(x[i] > 0)) {
          x[i] = 0;
          free_[i] = 0;
        }
      }
    }
    // A variable excluded earlier may become useful once the free set changes.
    if (outer % 8 == 7) std::fill(excluded_.begin(), excluded_.end(), 0);
  }
  return SolverInfo::NoConvergence;
}

bool NnlsSolver::accept(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x) {
  const double kkt = kktError(b, x);
  if (kkt <= tol_) {
    kkt_ = kkt;
    return true;
  }
  if (!(kkt >= kkt_)) kkt_ = kkt, best_ = x;  // kkt_ starts at +inf: keep the best point seen
  return false;
}

SolverInfo NnlsSolver::solve(const Eigen::Ref<const Eigen::VectorXd>& b, Eigen::Ref<Eigen::VectorXd> x,
                             bool warmStart) {
  const int n = size();
  require(b.size() == n && x.size() == n, "NnlsSolver::solve: sizes do not match the Gram matrix (n=", n,
          ", b=", b.size(), ", x=", x.size(), ")");
  iterations_ = 0;
  fallback_ = false;
  polished_ = false;
  breakdown_ = false;
  refine_ = false;
  warmLawsonHanson_ = false;
  kkt_ = 0;
  if (!b.allFinite() || !gram_.allFinite()) {
    x.setZero();
    return info_ = SolverInfo::InvalidInput;
  }
  if (n == 0) return info_ = SolverInfo::Success;
  if (!warmStart || !x.allFinite()) x.setZero();
  kkt_ = std::numeric_limits<double>::infinity();
  chol_.reset(gram_.data(), n, n, ridgeAbs_);
  bool pdSettled = false;
  if (primalDual_ && warmStart && warmPath_ == WarmPath::LawsonHanson) {
    // This Gram's sweeps were slow: one variable a step from the neighbour's point. G is full
    // rank here (the sweep is on), so a warm start loses nothing Lawson–Hanson from zero keeps.
    warmLawsonHanson_ = true;
    pivotTol_ = kPrecisePivot;
    for (int i = 0; i < n; ++i)
      if (!(x[i] > 0)) x[i] = 0;
    if (lawsonHanson(b, x) == SolverInfo::Success && accept(b, x)) return info_ = SolverInfo::Success;
    // Not certified: the full path below, from the best point seen.
    fallback_ = true;
    x = best_;
    chol_.reset(gram_.data(), n, n, ridgeAbs_);
  }
  if (primalDual_) {
    // The sweep admits nearly dependent columns (the ridge keeps their pivots positive): with
    // P > nu a nearly singular free block is an ill-conditioned window, not a rank deficiency,
    // and dropping its columns would leave their KKT conditions unmet. Well-conditioned
    // blocks never come near this threshold, so their path is unchanged.
    pivotTol_ = kPrecisePivot;
    bool started = true;
    if (warmStart) {
      for (int i = 0; i < n; ++i) free_[i] = x[i] > 0;
    } else {
      // Cold start: the unconstrained minimiser, from a factor of G shared by every solve
      // against this Gram, predicts the free set well ({z > 0}).
      started = unconstrained(b);
      for (int i = 0; i < n; ++i) free_[i] = z_[i] > 0;
    }
    pdSettled = started && primalDual(b, x);
    if (warmStart && warmPath_ == WarmPath::Probe) {
      // The majority of the Gram's first kProbes warm sweeps decides (the first alone starts
      // from another window's solution and is no guide).
      // A sweep that cycles decides at once.
      slowProbes_ += !pdSettled || iterations_ > kSlowSweeps;
      if (!pdSettled) warmPath_ = WarmPath::LawsonHanson;
      else if (++probes_ == kProbes) warmPath_ = 2 * slowProbes_ > kProbes ? WarmPath::LawsonHanson : WarmPath::Sweep;
    }
    if (pdSettled && accept(b, x)) return info_ = SolverInfo::Success;
    fallback_ = true;
  }
  SolverInfo lh = SolverInfo::Success;
  if (!pdSettled) {
    // Lawson–Hanson from the origin (always feasible, always terminates). It keeps the free
    // columns independent, so for rank-deficient G (sweep off) the answer is a basic solution
    // (at most rank(G) non-zeros); a warm start could not promise that.
    // With the sweep on, G has full rank and a warm point (x is still the caller's: the sweep
    // writes it only when it settles) is as good a start and far closer.
    if (!(primalDual_ && warmStart)) x.setZero();
    for (int i = 0; i < n; ++i)
      if (!(x[i] > 0)) x[i] = 0;
    pivotTol_ = primalDual_ && warmStart ? kPrecisePivot : dense::ActiveCholesky::kDependent;
    chol_.reset(gram_.data(), n, n, ridgeAbs_);
    lh = lawsonHanson(b, x);
    if (accept(b, x)) return info_ = SolverInfo::Success;
  }
  // The caller's iteration limit (setMaxIterations) is final; the automatic one may have been
  // spent on columns that were excluded as dependent, which the polish admits.
  const bool limitReached = lh == SolverInfo::NoConvergence && maxIterations_ > 0;
  if (!limitReached) {
    // Polish: the point is feasible but its KKT error is above tolerance (an ill-conditioned
    // free block, or a column Lawson–Hanson had to exclude). Admit nearly dependent columns
    // and refine every free-set solve, then sweep again from the best point (plus the bound
    // variables that want to enter), and settle with Lawson–Hanson from there if need be.
    polished_ = true;
    refine_ = true;
    pivotTol_ = kPrecisePivot;
    x = best_;
    const double gtol = tol_ * std::max(b.lpNorm<Eigen::Infinity>(), 1e-300);
    if (primalDual_) {
      xw_ = x;
      gradient(b, xw_);
      for (int i = 0; i < n; ++i) free_[i] = x[i] > 0 || grad_[i] < -gtol;
      chol_.reset(gram_.data(), n, n, ridgeAbs_);
      if (primalDual(b, x) && accept(b, x)) return info_ = SolverInfo::Success;
      x = best_;
    }
    chol_.reset(gram_.data(), n, n, ridgeAbs_);
    lh = lawsonHanson(b, x);
    if (accept(b, x)) return info_ = SolverInfo::Success;
  }
  // Not optimal to tolerance in double precision: hand back the best feasible point seen and
  // say so; kktViolation() reports what was achieved.
  x = best_;
  return info_ = limitReached || !breakdown_ ? SolverInfo::NoConvergence : SolverInfo::NumericalIssue;
}

}  // namespace vitrail
