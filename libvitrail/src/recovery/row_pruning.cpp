// SPDX-License-Identifier: Apache-2.0
#include "row_pruning.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

namespace vitrail::detail {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// `value` with its low mantissa bits cleared: never larger than `value`.
float truncateMantissa(float value, int bits) {
  if (bits >= 23 || !std::isfinite(value) || value == 0.f) return value;
  std::uint32_t u;
  std::memcpy(&u, &value, sizeof u);
  u &= ~((std::uint32_t(1) << (23 - bits)) - 1);
  float out;
  std::memcpy(&out, &u, sizeof out);
  return out;
}

// Keeps the entries of `set` whose weight is positive.
void dropZeros(std::vector<int>& set, Eigen::VectorXd& w) {
  std::size_t k = 0;
  for (std::size_t a = 0; a < set.size(); ++a)
    if (w[a] > 0) {
      set[k] = set[a];
      w[k] = w[a];
      ++k;
    }
  set.resize(k);
  w.conservativeResize(std::int64_t(k));
}


// Automatic weight precision (weightBits < 0): the fewest mantissa bits in [kAutoBitsMin,
// kAutoBitsMax] whose rounding the row's data cannot see. At most 10 bits, so that every
// rounded weight is a half float and the file stores it in 2 bytes.
constexpr int kAutoBitsMin = 3, kAutoBitsMax = 10;
// "Cannot see": the RSS rises by at most kRoundingRss σ̂² (what one noise draw moves it by, which
// no F-test could tell) and no slot's mass moves by more than kRoundingMass of its standard
// error (+2% of the mass's error variance). Measured: the mass bound keeps a 64² homogeneous
// slab (relit at 59 dB) within 0.01 dB of unrounded weights, where 7 fixed bits cost 0.85 dB.
constexpr double kRoundingRss = 1.0, kRoundingMass = 0.15;

}  // namespace

// Fits the terms in `set` (indices into the row's terms); returns their weights in `w` (same
// order) and the RSS.
double RowPruner::fit(const std::vector<int>& set, Eigen::VectorXd& w) {
  const RowProblem& p = *p_;
  const int n = int(set.size());
  w.setZero(n);
  if (n == 0) return p.yy;
  if (!p.capped) {
    sub_.resize(n, n);
    qsub_.resize(n);
    for (int a = 0; a < n; ++a) {
      qsub_[a] = p.q[set[a]];
      for (int b = 0; b < n; ++b) sub_(a, b) = p.Q(set[a], set[b]);
    }
    nnls_.compute(sub_);
    x_.setZero(n);
    nnls_.solve(qsub_, x_, false);
    w = x_;
  } else {
    // The l1-ball solver takes equal blocks, one per slot: pad each slot's block with
    // zero variables (zero Gram rows: they never join, as their gradient is 0).
    const int S = int(p.cap.size());
    std::vector<int>& count = count_;
    count.assign(std::size_t(S), 0);
    for (int a = 0; a < n; ++a) ++count[p.slot[set[a]]];
    const int m = std::max(1, *std::max_element(count.begin(), count.end()));
    std::vector<int>& pos = pos_;
    pos.resize(std::size_t(n));
    std::fill(count.begin(), count.end(), 0);
    for (int a = 0; a < n; ++a) {
      const int s = p.slot[set[a]];
      pos[a] = s * m + count[s]++;
    }
    pad_.setZero(S * m, S * m);
    qpad_.setZero(S * m);
    for (int a = 0; a < n; ++a) {
      qpad_[pos[a]] = p.q[set[a]];
      for (int b = 0; b < n; ++b) pad_(pos[a], pos[b]) = p.Q(set[a], set[b]);
    }
    muv_.resize(S);
    for (int s = 0; s < S; ++s) muv_[s] = p.cap[s];
    l1_.compute(pad_, S);
    xpad_.setZero(S * m);
    l1_.solve(qpad_, muv_, xpad_, false);
    for (int a = 0; a < n; ++a) w[a] = std::max(0.0, xpad_[pos[a]]);
  }
  return residual(set, w);
}

// Whether every slot's weights sum to less than its cap: a capped fit whose caps do not bind is
// the unconstrained one (the l1-ball solve lands within rounding of its cap when one binds).
bool RowPruner::capsSlack(const std::vector<int>& set, const Eigen::VectorXd& w) const {
  const RowProblem& p = *p_;
  sums_.assign(p.cap.size(), 0.0);
  for (std::size_t a = 0; a < set.size(); ++a) sums_[std::size_t(p.slot[set[a]])] += w[std::int64_t(a)];
  for (std::size_t s = 0; s < p.cap.size(); ++s)
    if (!(sums_[s] < p.cap[s] * (1 - 1e-9))) return false;
  return true;
}

double RowPruner::residual(const std::vector<int>& set, const Eigen::VectorXd& w) const {
  const RowProblem& p = *p_;
  double r = p.yy;
  for (std::size_t a = 0; a < set.size(); ++a) {
    r -= 2 * p.q[set[a]] * w[a];
    for (std::size_t b = 0; b < set.size(); ++b) r += w[a] * p.Q(set[a], set[b]) * w[b];
  }
  return std::max(0.0, r);
}

// Inverse of Q_FF for the terms in `set`. A tiny ridge keeps near-duplicate atoms
// factorisable; the inverse only ranks candidates and proposes refits, which are checked.
void RowPruner::inverseOf(const std::vector<int>& set) {
  const int n = int(set.size());
  Eigen::MatrixXd& sub = invSub_;
  sub.resize(n, n);
  double trace = 0;
  for (int a = 0; a < n; ++a) {
    for (int b = 0; b < n; ++b) sub(a, b) = p_->Q(set[a], set[b]);
    trace += sub(a, a);
  }
  sub.diagonal().array() += 1e-12 * trace / std::max(1, n) + std::numeric_limits<double>::min();
  // The inverse lives in the top-left n × n of inv_, whose storage only grows (removals shrink
  // its logical size, not the buffer).
  if (inv_.rows() < n) inv_.resize(n, n);
  invN_ = n;
  llt_.compute(sub);
  if (llt_.info() == Eigen::Success) inv_.topLeftCorner(n, n) = llt_.solve(Eigen::MatrixXd::Identity(n, n));
  else inv_.topLeftCorner(n, n) = sub.diagonal().cwiseInverse().asDiagonal();
}

// Removes index j from the inverse of a symmetric matrix (Schur complement: O(n²)).
void RowPruner::removeFromInverse(int j) {
  const int n = invN_;
  const double d = inv_(j, j);
  col_ = inv_.col(j).head(n);
  inv_.topLeftCorner(n, n) -= col_ * (col_.transpose() / d);
  // Delete row and column j.
  for (int a = j; a + 1 < n; ++a) inv_.row(a).head(n) = inv_.row(a + 1).head(n);
  for (int a = j; a + 1 < n; ++a) inv_.col(a).head(n - 1) = inv_.col(a + 1).head(n - 1);
  invN_ = n - 1;
}

// Whether rounding the kept (term, weight) pairs to `bits` mantissa bits is invisible. The refit
// is stationary on its support (the mass rescale moves it by ~0.1%), so the RSS increase of a
// weight change Δ is ΔᵀQΔ.
bool RowPruner::roundingInvisible(const std::vector<std::pair<int, double>>& kept, int bits, double sigma2,
                                  int S) const {
  const RowProblem& p = *p_;
  const std::size_t n = kept.size();
  std::vector<double>& d = roundDelta_;
  std::vector<double>& mass = roundMass_;
  d.resize(n);
  mass.assign(std::size_t(S), 0.0);
  for (std::size_t a = 0; a < n; ++a) {
    d[a] = double(roundMantissa(float(kept[a].second), bits)) - kept[a].second;
    mass[std::size_t(p.slot[kept[a].first])] += p.h[std::size_t(kept[a].first)] * d[a];
  }
  for (int s = 0; s < S; ++s)
    if (std::abs(mass[std::size_t(s)]) > kRoundingMass * massSe_[std::size_t(s)]) return false;
  double rss = 0;
  for (std::size_t a = 0; a < n; ++a)
    for (std::size_t b = 0; b < n; ++b) rss += d[a] * p.Q(kept[a].first, kept[b].first) * d[b];
  return rss <= kRoundingRss * sigma2;
}

void RowPruner::prune(const RowProblem& p, int S, bool eliminate, const CodePruningOptions& opt, PrunedRow& out) {
  p_ = &p;
  out.kept.clear();
  out.rssIncrease = 0;
  out.hasRss = false;
  out.bits = 0;
  const int n = int(p.slot.size());
  if (n == 0) return;

  // Full-support refit, then backward elimination. Without elimination the row keeps its own
  // weights: a refit on their support only re-solves one solve's code (a no-op), while for
  // eq. (11)'s average of R window solves it is another estimate, which over-fits the few
  // directions that such light resolves (measured, 32² slab, 105 sunrise frames, δ = 1: relit
  // line / checkerboard / floodlight 34.1 / 31.2 / 40.0 dB refit against 37.0 / 34.6 / 42.2).
  set_.resize(n);
  for (int e = 0; e < n; ++e) set_[e] = e;
  const bool refit = eliminate || opt.maxTerms > 0;
  double rss;
  if (refit) {
    rss = fit(set_, w_);
  } else {
    w_ = p.weights.cwiseMax(0.0);
    rss = residual(set_, w_);
  }
  dropZeros(set_, w_);
  // Whether w_ is the unconstrained least-squares solution on its support (every weight
  // positive, no cap binding): then a removal's refit is a rank-one downdate.
  bool leastSquares = !p.capped || capsSlack(set_, w_);
  const double rss0 = rss;
  const double sigma2 = rss0 / double(std::max(1, p.frames - int(set_.size())));
  // Removal cost of term j in an unconstrained refit: α_j² / (Q_FF⁻¹)_jj, and the refit
  // itself α − Q_FF⁻¹ e_j α_j / (Q_FF⁻¹)_jj. Both are exact while the weights are the
  // unconstrained least-squares solution (all positive, no cap binding); otherwise the
  // refit is a full non-negative (capped) solve.
  // (Always formed: the masses' standard errors below need it even when nothing is eliminated.)
  invN_ = 0;
  if (set_.size() > 1) inverseOf(set_);
  // Mass (what smooth light sees) per slot, and its standard error in the full fit:
  // σ̂² hᵀ Q_FF⁻¹ h over the slot's terms.
  mass0_.assign(S, 0.0);
  massSe_.assign(S, 0.0);
  for (std::size_t e = 0; e < set_.size(); ++e) mass0_[p.slot[set_[e]]] += p.h[set_[e]] * w_[std::int64_t(e)];
  if (set_.size() > 1 && invN_ == int(set_.size()))
    for (std::size_t a = 0; a < set_.size(); ++a)
      for (std::size_t b = 0; b < set_.size(); ++b)
        if (p.slot[set_[a]] == p.slot[set_[b]])
          massSe_[p.slot[set_[a]]] += p.h[set_[a]] * inv_(a, b) * p.h[set_[b]];
  if (set_.size() == 1 && p.Q(set_[0], set_[0]) > 0)
    massSe_[p.slot[set_[0]]] = p.h[set_[0]] * p.h[set_[0]] / p.Q(set_[0], set_[0]);
  for (int s = 0; s < S; ++s) massSe_[s] = std::sqrt(std::max(0.0, sigma2 * massSe_[s]));
  auto massMoved = [&](const std::vector<int>& set, const Eigen::VectorXd& wt) {
    std::vector<double>& m = massTry_;
    m.assign(std::size_t(S), 0.0);
    for (std::size_t e = 0; e < set.size(); ++e) m[p.slot[set[e]]] += p.h[set[e]] * wt[std::int64_t(e)];
    for (int s = 0; s < S; ++s)
      if (std::abs(m[s] - mass0_[s]) > opt.massTolerance * massSe_[s]) return true;
    return false;
  };
  while (set_.size() > 1) {
    const bool forced = opt.maxTerms > 0 && int(set_.size()) > opt.maxTerms;
    if (!forced && (opt.significance == 0 || !eliminate)) break;
    const int m = int(set_.size());
    int j = 0;
    double bestCost = kInf;
    for (int a = 0; a < m; ++a) {
      const double cost = w_[a] * w_[a] / std::max(inv_(a, a), std::numeric_limits<double>::min());
      if (cost < bestCost) bestCost = cost, j = a;
    }
    trial_ = set_;
    trial_.erase(trial_.begin() + j);
    bool unconstrained = leastSquares && inv_(j, j) > 0;
    if (unconstrained) {
      wTry_.resize(m - 1);
      const double step = w_[j] / inv_(j, j);
      for (int a = 0, b = 0; a < m; ++a)
        if (a != j) wTry_[b++] = w_[a] - inv_(a, j) * step;
      unconstrained = (wTry_.array() > 0).all() && (!p.capped || capsSlack(trial_, wTry_));
    }
    const double rssTry = unconstrained ? residual(trial_, wTry_) : fit(trial_, wTry_);
    if (!forced && (rssTry - rss > opt.significance * sigma2 || rssTry - rss0 > opt.maxRssIncrease * rss0 ||
                    massMoved(trial_, wTry_)))
      break;
    set_.swap(trial_);
    w_ = wTry_;
    rss = rssTry;
    if (unconstrained) {
      removeFromInverse(j);
    } else {
      dropZeros(set_, w_);
      if (set_.size() > 1) inverseOf(set_);
      leastSquares = !p.capped || capsSlack(set_, w_);
    }
  }
  if (rss0 > 0) out.rssIncrease = (rss - rss0) / rss0, out.hasRss = true;

  // Kept terms in their original order, with the refit's weights.
  kept_.resize(set_.size());
  for (std::size_t e = 0; e < set_.size(); ++e) kept_[e] = {set_[e], w_[std::int64_t(e)]};
  if (opt.keepMass && set_.size() < std::size_t(n)) {
    // Removing small positive terms loses mass that the refit does not fully give back:
    // the same sign at every pixel, a bias that smooth light sees over the whole window.
    // Each slot is scaled back to the full fit's mass (within its cap).
    std::vector<double> m(S, 0.0), l1(S, 0.0);
    for (const auto& [e, weight] : kept_) m[p.slot[e]] += p.h[e] * weight, l1[p.slot[e]] += weight;
    for (auto& [e, weight] : kept_) {
      const int s = p.slot[e];
      if (m[s] > 0) weight *= std::min(mass0_[s] / m[s], p.cap[s] / l1[s]);
    }
  }
  std::sort(kept_.begin(), kept_.end());
  // Weight precision: fixed, or the fewest bits whose rounding the data cannot see.
  int bits = opt.weightBits;
  if (bits < 0) {
    bits = kAutoBitsMax;
    for (int b = kAutoBitsMin; b < kAutoBitsMax; ++b)
      if (roundingInvisible(kept_, b, sigma2, S)) {
        bits = b;
        break;
      }
  }
  out.bits = bits;
  // Rounding to nearest may lift a capped slot above its cap: such slots truncate instead.
  std::vector<double> rounded(S, 0.0);
  for (const auto& [e, weight] : kept_) rounded[p.slot[e]] += roundMantissa(float(weight), bits);
  for (const auto& [e, weight] : kept_) {
    const int s = p.slot[e];
    const float wgt = rounded[s] > p.cap[s] ? truncateMantissa(float(std::min(weight, p.cap[s])), bits)
                                            : roundMantissa(float(weight), bits);
    if (wgt > 0) out.kept.emplace_back(e, wgt);
  }
}

void describePruning(Metadata& md, const CodePruningReport& report, const CodePruningOptions& opt) {
  md["mean_terms"] = report.meanTermsAfter;
  md["pruned_terms_before"] = report.termsBefore;
  md["pruned_mean_terms_before"] = report.meanTermsBefore;
  md["pruned_significance"] = opt.significance;
  md["pruned_max_rss_increase"] = opt.maxRssIncrease;
  md["pruned_max_terms"] = std::int64_t(opt.maxTerms);
  md["pruned_mean_rss_increase"] = report.meanRssIncrease;
  md["pruned_resolved_directions"] = std::int64_t(report.resolvedDirections);
  md["pruned_elimination"] = std::int64_t(report.eliminated ? 1 : 0);
  if (opt.weightBits >= 0) md["weight_bits"] = std::int64_t(opt.weightBits);
  else md["weight_bits"] = std::string("auto");
  md["mean_weight_bits"] = report.meanWeightBits;
}

}  // namespace vitrail::detail
