// SPDX-License-Identifier: Apache-2.0
#include "working_set.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "vitrail/model/error.h"

namespace vitrail::detail {

namespace {
// Violators that join per check: enough that a new window's atoms arrive in a few rounds, few
// enough that the set stays close to what the codes use.
constexpr int kJoinPerCheck = 16;
// Rounds of one pixel. Each adds atoms the restricted optimum lacked, so the objective falls and
// no set repeats; this bounds a pathological case (the solution stays feasible, reported as not
// converged).
constexpr int kMaxRounds = 200;
}  // namespace

void AtomWorkingSet::init(const Eigen::MatrixXd& design, const double* byRow, const dense::RowPanelsF& screen,
                          int groups, double tolerance, int capacity) {
  design_ = &design;
  byRow_ = byRow;
  screen_ = &screen;
  K_ = int(design.rows());
  nu_ = int(design.cols());
  S_ = groups;
  tol_ = tolerance;
  capacity_ = std::max(1, std::min(K_, capacity));
  atoms_.clear();
  used_.clear();
  slotOf_.assign(K_, -1);
  inUsed_.assign(K_, 0);
  sub_.setZero(capacity_, nu_);
  solver_.setDictionary(sub_, S_);
  solver_.setTolerance(tol_);
  dirty_ = true;
  windowed_ = false;
  qW_.resize(std::int64_t(S_) * capacity_);
  aW_.resize(std::int64_t(S_) * capacity_);
  u_.resize(std::int64_t(S_) * nu_);
  v_.resize(std::int64_t(S_) * nu_);
  gf_.resize(std::size_t(S_) * K_);
  vf_.resize(std::size_t(S_) * nu_);
  row_.resize(nu_);
  violators_.reserve(K_);
  keep_.reserve(K_);
  restricted_ = added_ = 0;
}

void AtomWorkingSet::clear() {
  rebuild({});
  for (int k : used_) inUsed_[k] = 0;
  used_.clear();
}

void AtomWorkingSet::supportOf(const Eigen::VectorXd& alpha) {
  keep_.clear();
  for (int s = 0; s < S_; ++s)
    for (int k = 0; k < K_; ++k)
      if (alpha[std::int64_t(s) * K_ + k] > 0) keep_.push_back(k);
}

void AtomWorkingSet::rebuild(const std::vector<int>& keep) {
  for (int k : atoms_) slotOf_[k] = -1;
  atoms_.clear();
  sub_.setZero();
  for (int k : keep) {
    if (slotOf_[k] >= 0 || int(atoms_.size()) == capacity_) continue;
    slotOf_[k] = int(atoms_.size());
    sub_.row(int(atoms_.size())) = design_->row(k);
    atoms_.push_back(k);
  }
  dirty_ = true;
}

bool AtomWorkingSet::add(int k) {
  if (slotOf_[k] >= 0) return true;
  if (int(atoms_.size()) == capacity_) return false;
  const int j = int(atoms_.size());
  slotOf_[k] = j;
  atoms_.push_back(k);
  row_ = Eigen::Map<const Eigen::VectorXd>(byRow_ + std::size_t(k) * nu_, nu_);
  sub_.row(j) = row_.transpose();
  // One atom: the solver keeps its window and cached columns (a bulk change re-forms them).
  if (!dirty_) solver_.replaceAtom(j, row_.data());
  return true;
}

void AtomWorkingSet::beginWindow(const Eigen::MatrixXd& gram) {
  // A set that filled up restarts from what the last window's codes used.
  if (4 * int(atoms_.size()) > 3 * capacity_) rebuild(used_);
  for (int k : used_) inUsed_[k] = 0;
  used_.clear();
  windowed_ = false;
  setGram(gram);
}

void AtomWorkingSet::setGram(const Eigen::MatrixXd& gram) {
  gram_ = &gram;
  windowed_ = false;
}

void AtomWorkingSet::sync() {
  if (dirty_) {
    solver_.setDictionary(sub_, S_);  // same shape: no allocation
    solver_.setTolerance(tol_);
    dirty_ = false;
    windowed_ = false;
  }
  if (!windowed_) {
    solver_.computeWindow(*gram_);
    windowed_ = true;
  }
}

void AtomWorkingSet::supportGram(const std::vector<std::pair<int, int>>& terms, Eigen::MatrixXd& Q) {
  vars_.resize(terms.size());
  for (std::size_t e = 0; e < terms.size(); ++e) {
    const int j = slotOf_[terms[e].second];
    require(j >= 0, "AtomWorkingSet::supportGram: atom ", terms[e].second, " is not in the set");
    vars_[e] = terms[e].first * capacity_ + j;
  }
  solver_.gramBlock(vars_.data(), int(vars_.size()), Q);
}

SolverInfo AtomWorkingSet::solve(const Eigen::VectorXd& b, const Eigen::VectorXd& mu, Eigen::VectorXd& alpha,
                                 bool warm) {
  fallback_ = false;
  if (warm) {
    // The start's atoms join; if they do not fit, the set restarts from them and this window's codes.
    bool fits = true;
    for (int s = 0; s < S_ && fits; ++s)
      for (int k = 0; k < K_ && fits; ++k)
        if (alpha[std::int64_t(s) * K_ + k] > 0) fits = add(k);
    if (!fits) {
      supportOf(alpha);
      keep_.insert(keep_.end(), used_.begin(), used_.end());
      rebuild(keep_);
    }
  } else {
    alpha.setZero();
  }
  SolverInfo info = SolverInfo::Success;
  bool start = warm;
  const int W = capacity_;
  for (int round = 0;; ++round) {
    sync();
    const int rows = int(atoms_.size());  // the rest are zero atoms: q = 0 there
    qW_.setZero();
    for (int s = 0; s < S_; ++s) {
      qW_.segment(std::int64_t(s) * W, rows).noalias() = sub_.topRows(rows) * b.segment(std::int64_t(s) * nu_, nu_);
      for (int j = 0; j < W; ++j)
        aW_[std::int64_t(s) * W + j] = start && j < int(atoms_.size()) ? alpha[std::int64_t(s) * K_ + atoms_[j]] : 0.0;
    }
    info = solver_.solve(qW_, mu, aW_, start);
    ++restricted_;
    fallback_ = fallback_ || solver_.usedFallback();
    const int n = int(atoms_.size());
    alpha.setZero();
    u_.setZero();
    support_.clear();
    for (int s = 0; s < S_; ++s)
      for (int j = 0; j < n; ++j) {
        const double a = aW_[std::int64_t(s) * W + j];
        if (!(a > 0)) continue;
        alpha[std::int64_t(s) * K_ + atoms_[j]] = a;
        support_.push_back(s * K_ + atoms_[j]);
        // u = (I ⊗ D_W)ᵀ α_W, from the row-major design (sub_'s rows are strided).
        const double* d = byRow_ + std::size_t(atoms_[j]) * nu_;
        double* u = u_.data() + std::int64_t(s) * nu_;
        for (int m = 0; m < nu_; ++m) u[m] += a * d[m];
      }
    std::sort(support_.begin(), support_.end());
    const Eigen::VectorXd& theta = solver_.capMultipliers();
    // The restricted problem's scale is at most the whole problem's: checking against it is the
    // stricter test, so a pass certifies the whole problem.
    const double scale = std::max(solver_.kktScale(), 1e-300);
    const double worstW = solver_.kktViolation() * scale;
    // The whole dictionary's gradient, g = (I ⊗ D)(G u − b). A float product screens it: an
    // atom whose screened reduced gradient exceeds its error bound has r ≥ 0 exactly, so it is
    // neither a violator nor part of the reported violation; every other atom is computed in
    // double as before. The outcome is the double check's, bit for bit, at the cost of a
    // product that stays in L2 (the double design streams from L3 at K = 1024).
    v_.noalias() = *gram_ * u_;
    v_ -= b;
    double vmax[8] = {};
    for (std::size_t i = 0; i < vf_.size(); ++i) vf_[i] = float(v_[std::int64_t(i)]);
    for (int s = 0; s < S_; ++s) {
      dense::screenProducts(*screen_, vf_.data() + std::size_t(s) * nu_, gf_.data() + std::size_t(s) * K_);
      vmax[s] = v_.segment(std::int64_t(s) * nu_, nu_).cwiseAbs().maxCoeff();
    }
    const double errorScale = screen_->errorScale();
    const double gtol = 0.5 * tol_ * scale;
    violators_.clear();
    double worstOut = 0;
    for (int k = 0; k < K_; ++k) {
      if (slotOf_[k] >= 0) continue;
      bool certain = true;
      for (int s = 0; s < S_ && certain; ++s)
        if (mu[s] > 0)
          certain = double(gf_[std::size_t(s) * K_ + k]) + theta[s] -
                        (errorScale * screen_->rowL1[std::size_t(k)] * vmax[s] + dense::RowPanelsF::kAbsoluteError) >=
                    0;
      if (certain) continue;
      double r = std::numeric_limits<double>::infinity();
      for (int s = 0; s < S_; ++s)
        if (mu[s] > 0) r = std::min(r, dense::productRow(byRow_ + std::size_t(k) * nu_, nu_, v_.data() + std::int64_t(s) * nu_) + theta[s]);
      if (r < 0) worstOut = std::max(worstOut, -r);
      if (r < -gtol) violators_.emplace_back(r, k);
    }
    if (violators_.empty() || round == kMaxRounds) {
      kkt_ = std::max(worstW, worstOut) / scale;
      if (!violators_.empty() && info == SolverInfo::Success) info = SolverInfo::NoConvergence;
      for (int s = 0; s < S_; ++s)
        for (int j = 0; j < n; ++j)
          if (aW_[std::int64_t(s) * W + j] > 0 && !inUsed_[atoms_[j]]) inUsed_[atoms_[j]] = 1, used_.push_back(atoms_[j]);
      return info;
    }
    const int join = std::min<int>(kJoinPerCheck, int(violators_.size()));
    std::partial_sort(violators_.begin(), violators_.begin() + join, violators_.end());
    bool fits = true;
    for (int i = 0; i < join && fits; ++i) fits = add(violators_[i].second);
    if (!fits) {
      // Full: keep this solution's atoms and the violators (the window's other codes are refound).
      supportOf(alpha);
      for (int i = 0; i < join; ++i) keep_.push_back(violators_[i].second);
      rebuild(keep_);
    }
    added_ += join;
    start = true;
  }
}

}  // namespace vitrail::detail
