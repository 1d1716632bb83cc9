// SPDX-License-Identifier: Apache-2.0
#include "vitrail/solvers/l1ball.h"

#include <algorithm>
#include <climits>
#include <cmath>
#include <limits>

#include "vitrail/model/error.h"
#include "vitrail/solvers/dense.h"
#include "vitrail/solvers/cholesky_update.h"
#include "vitrail/solvers/detail/l1ball_kernels.h"

namespace vitrail {

namespace {

// All entries finite, in one vectorised pass (x·0 is NaN exactly for ±∞ and NaN).
template <class V>
bool allFinite(const V& v) {
  return (v.array() * 0.0).sum() == 0.0;
}

constexpr double kInf = std::numeric_limits<double>::infinity();
// A joining column whose pivot² is below this fraction of its diagonal is numerically
// dependent on the free ones (duplicated atoms, |F| = rank Q): it is exchanged for a free
// variable (see exchange()) instead of joining. In exact arithmetic a column with a negative
// reduced gradient is never dependent, so this only catches rounding; it is far below what
// ill-conditioned natural light produces for genuinely distinct atoms.
constexpr double kDependent = 1e-13;
// A block's sum within this relative slack of its cap counts as the cap binding.
constexpr double kBinding = 1e-10;
constexpr double kTiny = 1e-300;

// Columns ks[0..n) of the factored Q = (I ⊗ D) G (I ⊗ D)ᵀ into out (K × n, leading dimension
// ldo): w_j = G[:, block c(k_j)] D_{a_j}ᵀ, then Q[(b, ·), k_j] = D w_{j,b}, the second product for all
// n columns at once (D, K_d × ν, is the large operand: read once per batch, not per column).
// productColumns makes each column's bits independent of the batch, so the solver's cache and
// factoredGram agree bit for bit however the columns were grouped. w: (groups ν) × ≥ n scratch.
void factoredColumns(const dense::RowPanels& dict, const Eigen::MatrixXd& dictT, const Eigen::MatrixXd& window,
                     int groups, const int* ks, int n, double* out, Eigen::Index ldo, Eigen::MatrixXd& w) {
  const Eigen::Index nu = dictT.rows(), atoms = dictT.cols(), gn = Eigen::Index(groups) * nu;
  for (int j = 0; j < n; ++j) {
    const Eigen::Index c = ks[j] / atoms, a = ks[j] % atoms;
    w.col(j).noalias() = window.middleCols(c * nu, nu) * dictT.col(a);
  }
  for (Eigen::Index b = 0; b < groups; ++b)
    dense::productColumns(dict, w.data() + b * nu, gn, n, out + b * atoms, ldo);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Set-up (allocates)

void L1BallSolver::allocate() {
  const int K = K_;
  const int defaultCap = factored_ ? groups_ * nu_ + groups_ : 512;
  cap_ = std::max(1, std::min(K, maxSupport_ > 0 ? maxSupport_ : defaultCap));
  chol_.resize(cap_, cap_);
  z_.resize(cap_, groups_);
  schur_.resize(groups_, groups_);
  idx_.assign(cap_, -1);
  pos_.assign(K, -1);
  activeCaps_.assign(groups_, 0);
  excluded_.assign(K, 0);
  capActive_.assign(groups_, 0);
  colPtr_.assign(cap_, nullptr);
  cand_.assign(std::max(1, std::min(K, pricing_)), -1);
  cand2_.assign(K, -1);
  gmin_.resize(groups_);
  gmax_.resize(groups_);
  nCand_ = 0;
  gF_.resize(cap_);
  d_.resize(cap_);
  h_.resize(cap_);
  qw_.resize(K);
  g_.resize(K);
  mu_.resize(groups_);
  muIn_.resize(groups_);
  theta_.setZero(groups_);
  thetaStep_.setZero(groups_);
  thetaOut_.setZero(groups_);
  sums_.resize(groups_);
  dsums_.resize(groups_);
  sRhs_.resize(groups_);
  for (Eigen::VectorXd* v : {&fx_, &fQx_, &fy_, &fQy_, &fz_, &fQz_, &fgrad_, &fkeep_, &sortBuf_}) v->resize(K);
  n_ = 0;
  if (factored_) {
    const int want = cacheColumnsOpt_ > 0 ? cacheColumnsOpt_ : std::min(K, 256);
    cacheCols_ = std::min(K, std::max(want, cap_ + 8 + kColumnBatch));
    cache_.resize(K, cacheCols_);
    batchOut_.resize(K, kColumnBatch);
    batchW_.resize(groups_ * nu_, std::max(kColumnBatch, groups_));  // replaceAtom uses one column per group
    slotOf_.assign(K, -1);
    slotAtom_.assign(cacheCols_, -1);
    slotStamp_.assign(cacheCols_, 0);
    u_.resize(groups_ * nu_);
    v_.resize(groups_ * nu_);
  } else {
    cacheCols_ = 0;
    cache_.resize(0, 0);
    slotOf_.clear();
    slotAtom_.clear();
    slotStamp_.clear();
  }
  columnsFormed_ = 0;
  clock_ = 0;
}

L1BallSolver& L1BallSolver::compute(const Eigen::Ref<const Eigen::MatrixXd>& gram, int groups) {
  require(gram.rows() == gram.cols(), "L1BallSolver::compute: Gram matrix must be square, got ", gram.rows(), "x",
          gram.cols());
  require(groups >= 1, "L1BallSolver::compute: groups must be >= 1, got ", groups);
  require(gram.rows() % groups == 0, "L1BallSolver::compute: size ", gram.rows(), " is not divisible by groups=",
          groups);
  factored_ = false;
  dict_ = dense::RowPanels{};
  dictT_.resize(0, 0);
  window_.resize(0, 0);
  gram_ = gram;
  K_ = int(gram.rows());
  groups_ = groups;
  blockSize_ = K_ / groups;
  nu_ = atoms_ = 0;
  inputFinite_ = gram_.allFinite();
  dictFinite_ = true;
  allocate();
  ready_ = windowSet_ = true;
  return *this;
}

L1BallSolver& L1BallSolver::setDictionary(const Eigen::Ref<const Eigen::MatrixXd>& dict, int groups) {
  require(dict.rows() >= 1 && dict.cols() >= 1, "L1BallSolver::setDictionary: dictionary must be non-empty, got ",
          dict.rows(), "x", dict.cols());
  require(groups >= 1, "L1BallSolver::setDictionary: groups must be >= 1, got ", groups);
  factored_ = true;
  gram_.resize(0, 0);
  dictT_ = dict.transpose();
  {
    const Eigen::MatrixXd d = dict;
    dict_.assign(d.data(), d.rows(), d.cols(), d.rows());
  }
  atoms_ = int(dict.rows());
  nu_ = int(dict.cols());
  groups_ = groups;
  K_ = groups * atoms_;
  blockSize_ = atoms_;
  window_.setZero(groups * nu_, groups * nu_);
  dictFinite_ = dictT_.allFinite();
  inputFinite_ = false;
  allocate();
  ready_ = true;
  windowSet_ = false;
  return *this;
}

L1BallSolver& L1BallSolver::computeWindow(const Eigen::Ref<const Eigen::MatrixXd>& windowGram) {
  require(ready_ && factored_, "L1BallSolver::computeWindow: call setDictionary() first");
  require(windowGram.rows() == groups_ * nu_ && windowGram.cols() == groups_ * nu_,
          "L1BallSolver::computeWindow: window Gram must be ", groups_ * nu_, "x", groups_ * nu_, " (groups*nu), got ",
          windowGram.rows(), "x", windowGram.cols());
  window_ = windowGram;
  windowSet_ = true;
  windowFinite_ = window_.allFinite();
  inputFinite_ = dictFinite_ && windowFinite_;
  for (int s = 0; s < cacheCols_; ++s) {
    if (slotAtom_[s] >= 0) slotOf_[slotAtom_[s]] = -1;
    slotAtom_[s] = -1;
    slotStamp_[s] = 0;
  }
  columnsFormed_ = 0;
  return *this;
}

L1BallSolver& L1BallSolver::replaceAtom(int a, const double* values) {
  require(ready_ && factored_, "L1BallSolver::replaceAtom: call setDictionary() first");
  require(a >= 0 && a < atoms_, "L1BallSolver::replaceAtom: atom ", a, " is out of range [0, ", atoms_, ")");
  resetFreeSet();  // between solves: the next solve starts from its own free set
  nCand_ = 0;
  auto dk = dictT_.col(a);
  for (int i = 0; i < nu_; ++i) dk[i] = values[i];
  dict_.setRow(a, values);
  if (!dk.allFinite()) dictFinite_ = false;  // stays false until setDictionary
  for (int b = 0; b < groups_; ++b) {
    const int k = b * atoms_ + a;
    if (slotOf_[k] >= 0) slotAtom_[slotOf_[k]] = -1, slotStamp_[slotOf_[k]] = 0, slotOf_[k] = -1;
  }
  if (windowSet_) {
    inputFinite_ = dictFinite_ && windowFinite_;
    // Q[(b, a), (c, a')] = D_a G_bc D_a'ᵀ = (G_cb D_aᵀ)·D_a' for every cached column (c, a').
    for (int c = 0; c < groups_; ++c)
      for (int b = 0; b < groups_; ++b)
        batchW_.col(c).segment(Eigen::Index(b) * nu_, nu_).noalias() =
            window_.block(Eigen::Index(c) * nu_, Eigen::Index(b) * nu_, nu_, nu_) * dk;
    for (int t = 0; t < cacheCols_; ++t) {
      const int k = slotAtom_[t];
      if (k < 0) continue;
      const int c = k / atoms_, ak = k % atoms_;
      double* col = cache_.data() + std::size_t(t) * K_;
      for (int b = 0; b < groups_; ++b)
        col[b * atoms_ + a] = batchW_.col(c).segment(Eigen::Index(b) * nu_, nu_).dot(dictT_.col(ak));
    }
  }
  return *this;
}

Eigen::MatrixXd L1BallSolver::factoredGram(const Eigen::Ref<const Eigen::MatrixXd>& dict,
                                           const Eigen::Ref<const Eigen::MatrixXd>& windowGram, int groups) {
  require(groups >= 1, "L1BallSolver::factoredGram: groups must be >= 1, got ", groups);
  require(windowGram.rows() == groups * dict.cols() && windowGram.cols() == groups * dict.cols(),
          "L1BallSolver::factoredGram: window Gram must be ", groups * dict.cols(), " square, got ", windowGram.rows(),
          "x", windowGram.cols());
  const Eigen::MatrixXd dictT = dict.transpose();
  dense::RowPanels D;
  const Eigen::MatrixXd dictCopy = dict;
  D.assign(dictCopy.data(), dictCopy.rows(), dictCopy.cols(), dictCopy.rows());
  const Eigen::MatrixXd window = windowGram;
  const int K = int(groups * dict.rows());
  Eigen::MatrixXd Q(K, K);
  Eigen::MatrixXd w(groups * dict.cols(), kColumnBatch);
  std::vector<int> ks(kColumnBatch);
  for (int k0 = 0; k0 < K; k0 += kColumnBatch) {
    const int n = std::min(kColumnBatch, K - k0);
    for (int j = 0; j < n; ++j) ks[j] = k0 + j;
    factoredColumns(D, dictT, window, groups, ks.data(), n, Q.data() + std::size_t(k0) * K, K, w);
  }
  return Q;
}

L1BallSolver& L1BallSolver::setMaxSupport(int n) {
  require(n >= 0, "L1BallSolver::setMaxSupport: must be >= 0, got ", n);
  maxSupport_ = n;
  if (ready_) {
    const bool window = windowSet_;
    allocate();
    windowSet_ = window;
  }
  return *this;
}

L1BallSolver& L1BallSolver::setCacheColumns(int n) {
  require(n >= 0, "L1BallSolver::setCacheColumns: must be >= 0, got ", n);
  cacheColumnsOpt_ = n;
  if (ready_) {
    const bool window = windowSet_;
    allocate();
    windowSet_ = window;
  }
  return *this;
}

L1BallSolver& L1BallSolver::setPricingCandidates(int n) {
  require(n >= 0, "L1BallSolver::setPricingCandidates: must be >= 0, got ", n);
  pricing_ = n;
  if (ready_) {
    const bool window = windowSet_;
    allocate();
    windowSet_ = window;
  }
  return *this;
}

void L1BallSolver::requireReady(const char* where) const {
  require(ready_, where, ": call compute() or setDictionary() first");
  require(windowSet_, where, ": call computeWindow() after setDictionary()");
}

// ---------------------------------------------------------------------------------------------
// Columns of Q, gradients

void L1BallSolver::formColumns(const int* ks, int n) {
  // Slots first (least recently used among atoms that are not free: the factor, the gradients
  // and the refactorisations read the free ones' columns), stamped as they are taken so that
  // no two columns of the batch share one; cacheCols ≥ maxSupport + 8 + kColumnBatch (or = K)
  // leaves enough. Then one batched product and a copy into the slots.
  for (int j = 0; j < n; ++j) {
    int s = -1;
    long oldest = LONG_MAX;
    for (int t = 0; t < cacheCols_; ++t) {
      const int a = slotAtom_[t];
      if (a < 0) {
        s = t;
        break;
      }
      if (pos_[a] < 0 && slotStamp_[t] < oldest) oldest = slotStamp_[t], s = t;
    }
    if (slotAtom_[s] >= 0) slotOf_[slotAtom_[s]] = -1;
    slotAtom_[s] = ks[j];
    slotOf_[ks[j]] = s;
    slotStamp_[s] = ++clock_;
  }
  factoredColumns(dict_, dictT_, window_, groups_, ks, n, batchOut_.data(), K_, batchW_);
  for (int j = 0; j < n; ++j)
    std::copy_n(batchOut_.data() + std::size_t(j) * K_, K_, cache_.data() + std::size_t(slotOf_[ks[j]]) * K_);
  columnsFormed_ += n;
}

void L1BallSolver::prefetchColumns(const int* ks, int n) {
  if (!factored_) return;
  int batch[kColumnBatch];
  int m = 0;
  for (int i = 0; i < n; ++i) {
    const int k = ks[i];
    if (slotOf_[k] >= 0) continue;
    bool dup = false;
    for (int j = 0; j < m && !dup; ++j) dup = batch[j] == k;
    if (dup) continue;
    batch[m++] = k;
    if (m == kColumnBatch) formColumns(batch, m), m = 0;
  }
  if (m > 0) formColumns(batch, m);
}

void L1BallSolver::gramBlock(const int* vars, int n, Eigen::MatrixXd& out) {
  requireReady("L1BallSolver::gramBlock");
  for (int a = 0; a < n; ++a)
    require(vars[a] >= 0 && vars[a] < K_, "L1BallSolver::gramBlock: variable ", vars[a], " is outside [0, ", K_, ")");
  out.resize(n, n);
  prefetchColumns(vars, n);
  for (int b = 0; b < n; ++b) {
    const double* col = column(vars[b]);
    for (int a = 0; a < n; ++a) out(a, b) = col[vars[a]];
  }
  // Columns formed apart agree to rounding only.
  for (int b = 0; b < n; ++b)
    for (int a = b + 1; a < n; ++a) out(a, b) = out(b, a) = 0.5 * (out(a, b) + out(b, a));
}

const double* L1BallSolver::column(int k) {
  if (!factored_) return gram_.data() + std::size_t(k) * K_;
  int s = slotOf_[k];
  if (s < 0) {
    formColumns(&k, 1);
    s = slotOf_[k];
  }
  slotStamp_[s] = ++clock_;
  return cache_.data() + std::size_t(s) * K_;
}

void L1BallSolver::freeGradient(const Eigen::Ref<const Eigen::VectorXd>& x) {
  for (int i = 0; i < n_; ++i) gF_[i] = -qw_[idx_[i]];
  for (int j = 0; j < n_; ++j) {
    const double* col = column(idx_[j]);
    const double a = x[idx_[j]];
    for (int i = 0; i < n_; ++i) gF_[i] += col[idx_[i]] * a;
  }
}

void L1BallSolver::fullGradient(const Eigen::Ref<const Eigen::VectorXd>& x) {
  // Only the free variables can be non-zero: O(K·|F|), four columns per sweep of g (one load
  // and store of g per four columns instead of per column).
  using CVec = Eigen::Map<const Eigen::VectorXd>;
  int j = 0;
  for (; j + 4 <= n_; j += 4) {
    const double a0 = x[idx_[j]], a1 = x[idx_[j + 1]], a2 = x[idx_[j + 2]], a3 = x[idx_[j + 3]];
    const CVec c0(column(idx_[j]), K_), c1(column(idx_[j + 1]), K_), c2(column(idx_[j + 2]), K_),
        c3(column(idx_[j + 3]), K_);
    if (j == 0)
      g_ = a0 * c0 + a1 * c1 + a2 * c2 + a3 * c3 - qw_;
    else
      g_ += a0 * c0 + a1 * c1 + a2 * c2 + a3 * c3;
  }
  if (j == 0) g_ = -qw_;
  for (; j < n_; ++j) g_.noalias() += x[idx_[j]] * CVec(column(idx_[j]), K_);
}

void L1BallSolver::applyQ(const Eigen::VectorXd& v, Eigen::VectorXd& out) {
  if (!factored_) {
    out.setZero();
    for (int k = 0; k < K_; ++k)
      if (v[k] != 0.0) out.noalias() += v[k] * gram_.col(k);
    return;
  }
  // Q v = (I ⊗ D) G (I ⊗ D)ᵀ v, without forming Q: O(nnz·ν + (Gν)² + K ν).
  u_.setZero();
  for (int c = 0; c < groups_; ++c)
    for (int a = 0; a < atoms_; ++a) {
      const double x = v[c * atoms_ + a];
      if (x != 0.0) u_.segment(Eigen::Index(c) * nu_, nu_).noalias() += x * dictT_.col(a);
    }
  v_.noalias() = window_ * u_;
  for (int c = 0; c < groups_; ++c)
    out.segment(Eigen::Index(c) * atoms_, atoms_).noalias() = dictT_.transpose() * v_.segment(Eigen::Index(c) * nu_, nu_);
}

void L1BallSolver::denseGradient(const Eigen::Ref<const Eigen::VectorXd>& x) {
  fy_ = x;
  applyQ(fy_, g_);
  g_ -= qw_;
}

double L1BallSolver::scaleOf(const Eigen::Ref<const Eigen::VectorXd>& x) {
  double maxDiag = 0, maxX = 0;
  for (int i = 0; i < n_; ++i) {
    maxDiag = std::max(maxDiag, std::abs(column(idx_[i])[idx_[i]]));
    maxX = std::max(maxX, std::abs(x[idx_[i]]));
  }
  // The scale never shrinks within a solve: with q = 0 a shrinking x would otherwise keep
  // its own gradient "relatively" large all the way down to denormals.
  scaleSeen_ = std::max({scaleSeen_, qnorm_, maxDiag * maxX, kTiny});
  return scaleSeen_;
}

// ---------------------------------------------------------------------------------------------
// The factor of H = Q_FF + ρ E Eᵀ

bool L1BallSolver::appendFree(int k) {
  const double* col = column(k);
  const int c = groupOf(k);
  const double extra = capActive_[c] ? rho_ : 0.0;
  for (int i = 0; i < n_; ++i) h_[i] = col[idx_[i]] + (groupOf(idx_[i]) == c ? extra : 0.0);
  if (!dense::choleskyAppend(chol_.data(), n_, cap_, h_.data(), col[k] + extra, kDependent)) return false;
  idx_[n_] = k;
  pos_[k] = n_;
  ++n_;
  return true;
}

void L1BallSolver::removeFree(int p) {
  dense::choleskyRemove(chol_.data(), n_, cap_, p);
  pos_[idx_[p]] = -1;
  for (int i = p; i < n_ - 1; ++i) {
    idx_[i] = idx_[i + 1];
    gF_[i] = gF_[i + 1];
    pos_[idx_[i]] = i;
  }
  --n_;
}

bool L1BallSolver::refactor() {
  // Row i of the lower triangle from column idx_i, as appendFree builds it.
  double* L = chol_.data();
  for (int i = 0; i < n_; ++i) {
    const double* col = column(idx_[i]);
    const int ci = groupOf(idx_[i]);
    const double extra = capActive_[ci] ? rho_ : 0.0;
    for (int j = 0; j <= i; ++j)
      L[std::size_t(j) * cap_ + i] = col[idx_[j]] + (groupOf(idx_[j]) == ci ? extra : 0.0);
  }
  return dense::choleskyInPlace(L, n_, cap_);
}

void L1BallSolver::setRho() {
  // ρ of the order of Q's diagonal keeps H and the Schur complement both well scaled.
  double r = 0;
  for (int i = 0; i < n_; ++i) r = std::max(r, column(idx_[i])[idx_[i]]);
  rho_ = (r > 0 && std::isfinite(r)) ? r : 1.0;
}

void L1BallSolver::resetFreeSet() {
  for (int i = 0; i < n_; ++i) pos_[idx_[i]] = -1;
  n_ = 0;
  std::fill(capActive_.begin(), capActive_.end(), 0);
}

bool L1BallSolver::newtonStep(const Eigen::Ref<const Eigen::VectorXd>& x) {
  // Subproblem on (F, A) as a step d from x: Q_FF d + E θ = −g_F, Eᵀ d = r (r = μ_A − Eᵀx_F,
  // rounding-sized). With H = Q_FF + ρ E Eᵀ and θ = θ₀ + δθ:
  //   H d = b − E δθ,  b = −g_F − E θ₀ + ρ E r,  (Eᵀ H⁻¹ E) δθ = Eᵀ H⁻¹ b − r.
  // θ₀ (the block's mean of −g_F) matters: where the cap dominates (|g_F| ≫ ‖Q_FF‖‖x‖, e.g.
  // tiny Q against q) H⁻¹(−g_F) and H⁻¹Eθ are huge and nearly equal, and their difference d
  // would lose all its digits; with θ₀ taken out first, b is the small remainder.
  const int n = n_;
  double* L = chol_.data();
  sums_.setZero();
  dsums_.setZero();  // Σ g_F per block, then θ₀
  int m = 0;
  for (int c = 0; c < groups_; ++c)
    if (capActive_[c]) activeCaps_[m++] = c;
  for (int i = 0; i < n; ++i) {
    const int c = groupOf(idx_[i]);
    sums_[c] += x[idx_[i]];
    dsums_[c] += gF_[i];
  }
  for (int c = 0; c < groups_; ++c) {
    if (!capActive_[c]) {
      dsums_[c] = 0;
      continue;
    }
    int cnt = 0;
    for (int i = 0; i < n; ++i) cnt += groupOf(idx_[i]) == c;
    dsums_[c] = cnt > 0 ? -dsums_[c] / cnt : 0.0;
  }
  for (int i = 0; i < n; ++i) {
    const int c = groupOf(idx_[i]);
    d_[i] = capActive_[c] ? -gF_[i] - dsums_[c] + rho_ * (mu_[c] - sums_[c]) : -gF_[i];
  }
  dense::choleskySolve(L, n, cap_, d_.data());
  thetaStep_ = dsums_;
  if (m > 0) {
    for (int a = 0; a < m; ++a) {
      double* za = z_.data() + std::size_t(a) * cap_;
      for (int i = 0; i < n; ++i) za[i] = groupOf(idx_[i]) == activeCaps_[a] ? 1.0 : 0.0;
      dense::choleskySolve(L, n, cap_, za);
    }
    for (int a = 0; a < m; ++a) {
      const int ca = activeCaps_[a];
      double rhs = -(mu_[ca] - sums_[ca]);
      for (int i = 0; i < n; ++i)
        if (groupOf(idx_[i]) == ca) rhs += d_[i];
      sRhs_[a] = rhs;
      for (int b = 0; b < m; ++b) {
        const double* zb = z_.data() + std::size_t(b) * cap_;
        double s = 0;
        for (int i = 0; i < n; ++i)
          if (groupOf(idx_[i]) == ca) s += zb[i];
        schur_(a, b) = s;
      }
    }
    if (!dense::choleskyInPlace(schur_.data(), m, groups_)) return false;
    dense::choleskySolveInPlace(schur_.data(), m, groups_, sRhs_.data());
    for (int a = 0; a < m; ++a) {
      const double dth = sRhs_[a];
      thetaStep_[activeCaps_[a]] += dth;
      const double* za = z_.data() + std::size_t(a) * cap_;
      for (int i = 0; i < n; ++i) d_[i] -= dth * za[i];
    }
  }
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(d_[i])) return false;
  return true;
}

// ---------------------------------------------------------------------------------------------
// The active-set method

bool L1BallSolver::warmStart(Eigen::Ref<Eigen::VectorXd> x) {
  for (int k = 0; k < K_; ++k)
    if (!(x[k] > 0)) x[k] = 0;
  int nnz = 0;
  for (int c = 0; c < groups_; ++c) {
    auto blk = x.segment(Eigen::Index(c) * blockSize_, blockSize_);
    if (!(mu_[c] > 0)) {
      blk.setZero();
      continue;
    }
    const double s = blk.sum();
    if (s > mu_[c]) blk *= mu_[c] / s;  // into the cap, keeping the support
    for (int i = 0; i < blockSize_; ++i) nnz += blk[i] > 0;
  }
  if (nnz > cap_) return false;
  if (factored_) {
    // The start's columns in batches, not one product with D each.
    int m = 0;
    for (int k = 0; k < K_; ++k)
      if (x[k] > 0) cand2_[m++] = k;
    prefetchColumns(cand2_.data(), m);
  }
  for (int k = 0; k < K_; ++k)
    if (x[k] > 0 && !appendFree(k)) x[k] = 0;  // dependent on the earlier ones: drop it
  sums_.setZero();
  for (int i = 0; i < n_; ++i) sums_[groupOf(idx_[i])] += x[idx_[i]];
  bool anyCap = false;
  for (int c = 0; c < groups_; ++c)
    if (std::isfinite(mu_[c]) && mu_[c] > 0 && sums_[c] >= mu_[c] * (1 - kBinding)) capActive_[c] = 1, anyCap = true;
  if (anyCap) {
    setRho();
    if (!refactor()) return false;
  }
  scaleOf(x);  // the start point's magnitude sets the scale's floor
  return true;
}

SolverInfo L1BallSolver::activeSet(Eigen::Ref<Eigen::VectorXd> x, bool warm) {
  const int maxIt = maxIterations_ > 0 ? maxIterations_ : 4 * cap_ + 32;
  bool atOptimum = !warm;  // from zero, the empty subproblem is solved with θ = 0
  int entered = -1, refinements = 0;
  theta_.setZero();
  for (;;) {
    if (!atOptimum) {
      if (iterations_ >= maxIt) return SolverInfo::NoConvergence;
      ++iterations_;
      if (!gFreeValid_) freeGradient(x), gFreeValid_ = true;
      if (!newtonStep(x)) return SolverInfo::NumericalIssue;
      if (entered >= 0) {
        if (!(d_[n_ - 1] > 0)) {
          // Rounding made the joining variable unable to grow: back to the previous
          // subproblem (the factor's leading block is unchanged) and skip it.
          pos_[entered] = -1;
          --n_;
          excluded_[entered] = 1;
          ++excludedCount_;
          entered = -1;
          atOptimum = true;
          continue;
        }
        entered = -1;
      }
      // Ratio test: the longest step in [0, 1] along d that keeps x ≥ 0 and the slack caps.
      // A variable that reaches zero within rounding of the full step counts as blocking.
      constexpr double kSnap = 1e-14;
      double t = 1 + kSnap;
      int blockVar = -1, blockCap = -1;
      dsums_.setZero();
      for (int i = 0; i < n_; ++i) {
        dsums_[groupOf(idx_[i])] += d_[i];
        if (d_[i] < 0) {
          const double ti = x[idx_[i]] / -d_[i];
          if (ti < t) t = ti, blockVar = i;
        }
      }
      for (int c = 0; c < groups_; ++c)
        if (!capActive_[c] && std::isfinite(mu_[c]) && dsums_[c] > 0) {
          const double tc = std::max(0.0, mu_[c] - sums_[c]) / dsums_[c];
          if (tc < t) t = tc, blockCap = c, blockVar = -1;
        }
      t = std::min(t, 1.0);
      // The free gradient follows in O(|F|): the step solves Q_FF d = −g_F − Eθ, so after it
      // g_F ← (1 − t) g_F − t E θ. Full pricings refresh it from scratch.
      for (int i = 0; i < n_; ++i) {
        const int c = groupOf(idx_[i]);
        gF_[i] = (1 - t) * gF_[i] - (capActive_[c] ? t * thetaStep_[c] : 0.0);
      }
      bool snapped = false;
      for (int i = 0; i < n_; ++i) {
        const double old = x[idx_[i]], now = old + t * d_[i];
        // Landing on zero up to rounding puts the variable on its bound (exact zeros, and no
        // chasing of 1e-17 remnants through further steps).
        if (i == blockVar || now <= kSnap * old) {
          x[idx_[i]] = 0;
          snapped = true;
        } else {
          x[idx_[i]] = now;
        }
      }
      if (blockVar < 0 && blockCap < 0 && !snapped) {
        theta_ = thetaStep_;
        atOptimum = true;
        continue;
      }
      if (t > 0 && excludedCount_ > 0) {
        // The free set changed: a variable skipped earlier may be useful again.
        std::fill(excluded_.begin(), excluded_.end(), 0);
        excludedCount_ = 0;
      }
      if (snapped) {
        for (int i = n_ - 1; i >= 0; --i)
          if (!(x[idx_[i]] > 0)) {
            x[idx_[i]] = 0;
            removeFree(i);
          }
        // A cap whose block lost every free variable cannot bind (only μ = 0 could, and
        // such blocks are never free); it has no ρ term left in H either.
        for (int c = 0; c < groups_; ++c)
          if (capActive_[c]) {
            bool any = false;
            for (int i = 0; i < n_ && !any; ++i) any = groupOf(idx_[i]) == c;
            if (!any) capActive_[c] = 0;
          }
      }
      bool capHasFree = false;
      for (int i = 0; i < n_ && blockCap >= 0 && !capHasFree; ++i) capHasFree = groupOf(idx_[i]) == blockCap;
      if (capHasFree) {
        capActive_[blockCap] = 1;
        if (rho_ == 0) setRho();
        if (!refactor()) return SolverInfo::NumericalIssue;
      }
      continue;
    }

    // At the subproblem's optimum with multipliers θ.
    const double gtol = 0.5 * tol_ * scaleOf(x);
    int drop = -1;
    double worst = -gtol;
    for (int c = 0; c < groups_; ++c)
      if (capActive_[c] && theta_[c] < worst) worst = theta_[c], drop = c;
    if (drop >= 0) {
      capActive_[drop] = 0;  // the cap pulls the wrong way: let the block's sum fall
      if (!refactor()) {
        const int st = degenerateDrop(drop, x);
        if (st < 0) return SolverInfo::NumericalIssue;
      }
      atOptimum = false;
      continue;
    }
    // Pricing. Partial first: the candidates kept by the last full pricing, their gradients
    // from the free columns, O(|C|·|F|). A full pricing, O(K·|F|), only when none of them
    // may join, and always before optimality is declared. Any variable with a negative
    // reduced gradient is a valid choice; the short list only saves the K-long passes.
    int best = -1;
    double bestR = -gtol, bestG = 0;
    for (int j = 0; j < n_; ++j) colPtr_[j] = column(idx_[j]);
    for (int i = 0; i < nCand_; ++i) {
      const int k = cand_[i];
      if (pos_[k] >= 0 || excluded_[k]) continue;
      double gk = -qw_[k];
      for (int j = 0; j < n_; ++j) gk += x[idx_[j]] * colPtr_[j][k];
      const int c = groupOf(k);
      const double r = gk + (capActive_[c] ? theta_[c] : 0.0);
      if (r < bestR) bestR = r, best = k, bestG = gk;
    }
    // The list is used up when its best is much weaker than the last full pricing's best.
    if (best >= 0 && bestR > refreshRatio_ * lastFullBest_) best = -1, bestR = -gtol;
    const bool fullPricing = best < 0;
    if (fullPricing) {
      ++fullPricings_;
      fullGradient(x);
      for (int i = 0; i < n_; ++i) gF_[i] = g_[idx_[i]];  // drift of the O(|F|) updates ends here
      gFreeValid_ = true;
      // Pass 1 (vectorised): the most negative reduced gradient per block. Pass 2 lists the
      // variables within refreshRatio of it (they keep the list from running dry at once) and
      // finds the best eligible one; a third pass at −gtol is needed only when everything
      // that strong is ineligible (free or skipped).
      double lo = 0;
      for (int c = 0; c < groups_; ++c)
        if (mu_[c] > 0)
          lo = std::min(lo, g_.segment(Eigen::Index(c) * blockSize_, blockSize_).minCoeff() +
                                (capActive_[c] ? theta_[c] : 0.0));
      int m = 0;
      for (int pass = 0; pass < 2 && best < 0; ++pass) {
        const double thr = pass == 0 ? std::min(-gtol, refreshRatio_ * lo) : -gtol;
        if (pass == 1 && !(lo < thr)) break;
        m = 0;
        for (int c = 0; c < groups_; ++c) {
          if (!(mu_[c] > 0)) continue;
          const double th = capActive_[c] ? theta_[c] : 0.0;
          const int k0 = c * blockSize_, k1 = k0 + blockSize_;
          for (int k = k0; k < k1; ++k) {
            const double r = g_[k] + th;
            if (!(r < thr) || pos_[k] >= 0 || excluded_[k]) continue;
            if (r < bestR) bestR = r, best = k;
            if (m < pricing_) cand_[m++] = k;
            if (m == pricing_ && bestR <= lo) break;  // list full and the global minimum found
          }
          if (m == pricing_ && bestR <= lo) break;
        }
      }
      lastFullBest_ = bestR;
      nCand_ = m;
      if (best >= 0) bestG = g_[best];
    }
    if (best >= 0) {
      if (n_ >= cap_) return SolverInfo::NoConvergence;  // support past setMaxSupport
      if (!appendFree(best)) {
        // Numerically dependent on F: exchange it for a free variable if f can still fall.
        const int ex = exchange(best, x);
        if (ex < 0) return SolverInfo::NumericalIssue;
        if (ex != 1) {
          excluded_[best] = 1;
          ++excludedCount_;
        }
        if (ex > 0) atOptimum = false;  // x moved: re-optimise on the new F
        continue;
      }
      gF_[n_ - 1] = bestG;
      entered = best;
      atOptimum = false;
      continue;
    }
    // No variable may join. Check the free part with the fresh gradient; one or two more
    // Newton steps (iterative refinement) mop up rounding left by the updates.
    double viol = 0;
    for (int i = 0; i < n_; ++i) {
      const int c = groupOf(idx_[i]);
      viol = std::max(viol, std::abs(g_[idx_[i]] + (capActive_[c] ? theta_[c] : 0.0)));
    }
    if (viol <= gtol || refinements >= 2) return SolverInfo::Success;
    ++refinements;
    atOptimum = false;
  }
}

int L1BallSolver::degenerateDrop(int g, Eigen::Ref<Eigen::VectorXd> x) {
  // Without cap g the subproblem on F is singular: Q_FF has a null vector v with Σ_{F∩g} v ≠ 0
  // (with the cap, H was fine). Along v, f is linear with slope −θ_g Σ_{F∩g} v; with θ_g < 0,
  // lowering the block's sum lowers f without bound within F. v = −H⁻¹e_g (H with the cap:
  // H v = Q_FF v + ρ E Eᵀv = −e_g is solved by the null vector scaled to Eᵀv = −e_g). Follow
  // it to the first free variable reaching zero (or a slack cap filling), remove that one,
  // and the cap-less factor is regular again. Returns 0 on success, −1 on failure.
  capActive_[g] = 1;
  if (!refactor()) return -1;
  for (int i = 0; i < n_; ++i) h_[i] = groupOf(idx_[i]) == g ? 1.0 : 0.0;
  dense::choleskySolve(chol_.data(), n_, cap_, h_.data());
  double slope = 0;
  for (int i = 0; i < n_; ++i) h_[i] = -h_[i], slope += gF_[i] * h_[i];
  if (!(slope < 0)) return -1;
  sums_.setZero();
  dsums_.setZero();
  for (int i = 0; i < n_; ++i) {
    sums_[groupOf(idx_[i])] += x[idx_[i]];
    dsums_[groupOf(idx_[i])] += h_[i];
  }
  double t = kInf;
  int blockVar = -1;
  for (int i = 0; i < n_; ++i)
    if (h_[i] < 0) {
      const double ti = x[idx_[i]] / -h_[i];
      if (ti < t) t = ti, blockVar = i;
    }
  int blockCap = -1;
  for (int c = 0; c < groups_; ++c)
    if (c != g && !capActive_[c] && std::isfinite(mu_[c]) && dsums_[c] > 0) {
      const double tc = std::max(0.0, mu_[c] - sums_[c]) / dsums_[c];
      if (tc < t) t = tc, blockCap = c, blockVar = -1;
    }
  if (!std::isfinite(t)) return -1;
  for (int i = 0; i < n_; ++i) {
    const double now = x[idx_[i]] + t * h_[i];
    x[idx_[i]] = (i == blockVar || now <= 1e-14 * x[idx_[i]]) ? 0.0 : now;
  }
  for (int i = n_ - 1; i >= 0; --i)
    if (!(x[idx_[i]] > 0)) {
      x[idx_[i]] = 0;
      removeFree(i);
    }
  capActive_[g] = 0;
  if (blockCap >= 0) capActive_[blockCap] = 1;
  gFreeValid_ = false;
  return refactor() ? 0 : -1;
}

int L1BallSolver::exchange(int k, Eigen::Ref<Eigen::VectorXd> x) {
  // k's column is (numerically) in the span of F's: with c = H⁻¹ h_k, the direction
  // d = e_k − Σ_F c_i e_i has Q d ≈ 0 and keeps the active caps (Eᵀd ≈ 0), so f is linear
  // along it with slope g_k + θ_{g(k)} < 0 (k's reduced gradient). Move until a free variable
  // reaches zero (or a slack cap fills) and swap it for k, as the simplex method exchanges a
  // basis column: the span, hence the factor's conditioning, is kept. Without this, k would
  // only be skipped and its (rounding-sized, but negative) reduced gradient would stay.
  // Returns 1 after the exchange, 0 when no move is possible (x unchanged), 2 when x moved but
  // k could not join after all, −1 when a refactorisation failed.
  if (n_ == 0) return 0;
  dense::choleskySolveBackward(chol_.data(), n_, cap_, h_.data());  // h_ = L⁻¹h_k from appendFree
  const double* c = h_.data();
  const int gk = groupOf(k);
  sums_.setZero();
  dsums_.setZero();
  for (int i = 0; i < n_; ++i) {
    sums_[groupOf(idx_[i])] += x[idx_[i]];
    dsums_[groupOf(idx_[i])] -= c[i];
  }
  dsums_[gk] += 1;
  double t = kInf;
  int blockVar = -1, blockCap = -1;
  for (int i = 0; i < n_; ++i)
    if (c[i] > 0) {
      const double ti = x[idx_[i]] / c[i];
      if (ti < t) t = ti, blockVar = i;
    }
  for (int g = 0; g < groups_; ++g)
    if (!capActive_[g] && std::isfinite(mu_[g]) && dsums_[g] > 0) {
      const double tg = std::max(0.0, mu_[g] - sums_[g]) / dsums_[g];
      if (tg < t) t = tg, blockCap = g, blockVar = -1;
    }
  if (!(t > 0) || !std::isfinite(t) || !std::isfinite(c[0])) return 0;
  for (int i = 0; i < n_; ++i) {
    const double now = x[idx_[i]] - t * c[i];
    x[idx_[i]] = (i == blockVar || now <= 1e-14 * x[idx_[i]]) ? 0.0 : now;
  }
  x[k] = t;
  for (int i = n_ - 1; i >= 0; --i)
    if (!(x[idx_[i]] > 0)) {
      x[idx_[i]] = 0;
      removeFree(i);
    }
  if (blockCap >= 0) {
    capActive_[blockCap] = 1;
    if (rho_ == 0) setRho();
    if (!refactor()) return -1;
  }
  gFreeValid_ = false;
  if (excludedCount_ > 0) {
    std::fill(excluded_.begin(), excluded_.end(), 0);
    excludedCount_ = 0;
  }
  if (n_ < cap_ && appendFree(k)) return 1;
  // Still dependent (rounding): leave k out. x stays feasible (dropping x_k only lowers the
  // block sums), and the next Newton step re-optimises on F.
  x[k] = 0;
  return 2;
}

// ---------------------------------------------------------------------------------------------
// Fallback: FISTA with backtracking and adaptive restart

void L1BallSolver::project(const Eigen::VectorXd& v, Eigen::VectorXd& out) {
  for (int c = 0; c < groups_; ++c) {
    const std::size_t off = std::size_t(c) * blockSize_;
    detail::projectCappedSimplex(v.data() + off, blockSize_, mu_[c], out.data() + off, sortBuf_.data());
  }
}

SolverInfo L1BallSolver::fista(Eigen::Ref<Eigen::VectorXd> x) {
  auto f = [this](const Eigen::VectorXd& v, const Eigen::VectorXd& Qv) { return 0.5 * v.dot(Qv) - qw_.dot(v); };
  fy_ = x;
  project(fy_, fx_);
  // λ_max(Q) by a few power iterations (an underestimate: backtracking corrects it).
  fz_.setConstant(1.0 / std::sqrt(double(K_)));
  double lip = 0;
  for (int it = 0; it < 20; ++it) {
    applyQ(fz_, fQz_);
    const double nrm = fQz_.norm();
    if (!(nrm > 0) || !std::isfinite(nrm)) break;
    lip = nrm;
    fz_ = fQz_ / nrm;
  }
  if (!(lip > 0)) lip = 1;
  applyQ(fx_, fQx_);
  double fxv = f(fx_, fQx_), best = fxv;
  x = fx_;
  fy_ = fx_;
  fQy_ = fQx_;
  double t = 1;
  const double radiusScale = [this] {
    double r = 0;
    for (int c = 0; c < groups_; ++c) r += std::isfinite(mu_[c]) ? mu_[c] : 0.0;
    return r;
  }();
  for (int it = 0; it < fallbackIterations_; ++it) {
    ++fistaIterations_;
    fgrad_ = fQy_ - qw_;
    const double fyv = f(fy_, fQy_);
    for (int bt = 0; bt < 60; ++bt) {
      fz_ = fy_ - fgrad_ / lip;
      project(fz_, fz_);
      applyQ(fz_, fQz_);
      const double model = fyv + fgrad_.dot(fz_ - fy_) + 0.5 * lip * (fz_ - fy_).squaredNorm();
      if (f(fz_, fQz_) <= model + 1e-14 * std::abs(fyv)) break;
      lip *= 2;
    }
    if ((fy_ - fz_).dot(fz_ - fx_) > 0) t = 1;  // momentum points uphill: restart
    const double tn = 0.5 * (1 + std::sqrt(1 + 4 * t * t));
    const double beta = (t - 1) / tn;
    fy_ = fz_ + beta * (fz_ - fx_);
    fQy_ = fQz_ + beta * (fQz_ - fQx_);
    fx_ = fz_;
    fQx_ = fQz_;
    t = tn;
    fxv = f(fx_, fQx_);
    if (fxv < best) best = fxv, x = fx_;
    if (it % 25 == 24) {
      // Frank–Wolfe gap at x_k (see the header), relative to scale·Σμ.
      double gap = 0, qn = std::max(qnorm_, kTiny);
      for (int c = 0; c < groups_; ++c) {
        const Eigen::Index off = Eigen::Index(c) * blockSize_;
        double mneg = 0, dot = 0, sum = 0;
        for (Eigen::Index k = off; k < off + blockSize_; ++k) {
          const double gk = fQx_[k] - qw_[k];
          mneg = std::max(mneg, -gk);
          dot += gk * fx_[k];
          sum += fx_[k];
        }
        gap += dot + (std::isfinite(mu_[c]) ? mu_[c] : sum) * mneg;
      }
      if (gap <= 0.1 * tol_ * qn * std::max(radiusScale, fx_.sum())) break;
    }
  }
  return SolverInfo::Success;
}

// ---------------------------------------------------------------------------------------------
// Certificate of the final point

void L1BallSolver::certify(Eigen::Ref<Eigen::VectorXd> x, bool fromFreeSet, bool gradientFresh) {
  // Feasibility to the last bit: clip, and pull each block inside its cap (rounding only: the
  // iterates keep the caps).
  bool changed = false;
  if (!fromFreeSet)
    for (int k = 0; k < K_; ++k)
      if (!(x[k] > 0)) x[k] = 0;
  for (int c = 0; c < groups_; ++c) {
    if (!std::isfinite(mu_[c])) continue;
    auto blk = x.segment(Eigen::Index(c) * blockSize_, blockSize_);
    const double s = blk.sum();
    if (s > mu_[c]) blk *= mu_[c] / s, changed = true;
  }
  // The support: F after the active-set method (its variables are positive, the rest zero),
  // every positive entry after the fallback.
  int m = 0;
  if (fromFreeSet) {
    for (int i = 0; i < n_; ++i)
      if (x[idx_[i]] > 0) cand2_[m++] = idx_[i];
  } else {
    for (int k = 0; k < K_; ++k)
      if (x[k] > 0) cand2_[m++] = k;
  }
  double maxDiag = 0;
  if (fromFreeSet) {
    if (changed || !gradientFresh) fullGradient(x);
    for (int i = 0; i < m; ++i) maxDiag = std::max(maxDiag, std::abs(column(cand2_[i])[cand2_[i]]));
  } else {
    denseGradient(x);
    for (int i = 0; i < m; ++i) {
      const int k = cand2_[i];
      double qkk;
      if (!factored_) {
        qkk = gram_(k, k);
      } else {
        const int c = groupOf(k), a = k % atoms_;
        const auto dk = dictT_.col(a);
        qkk = dk.dot(window_.block(Eigen::Index(c) * nu_, Eigen::Index(c) * nu_, nu_, nu_) * dk);
      }
      maxDiag = std::max(maxDiag, std::abs(qkk));
    }
  }
  double maxX = 0;
  for (int i = 0; i < m; ++i) maxX = std::max(maxX, x[cand2_[i]]);
  const double scale = std::max({scaleSeen_, qnorm_, maxDiag * maxX, kTiny});
  // Per block: sum, gᵀx and the range of g over the support; max(−g) over the whole block.
  sums_.setZero();
  dsums_.setZero();  // gᵀx per block
  for (int c = 0; c < groups_; ++c) gmin_[c] = kInf, gmax_[c] = -kInf;
  for (int i = 0; i < m; ++i) {
    const int k = cand2_[i], c = groupOf(k);
    sums_[c] += x[k];
    dsums_[c] += g_[k] * x[k];
    gmin_[c] = std::min(gmin_[c], g_[k]);
    gmax_[c] = std::max(gmax_[c], g_[k]);
  }
  double worst = 0, gap = 0, radiusSum = 0;
  for (int c = 0; c < groups_; ++c) {
    const double mneg = std::max(0.0, -g_.segment(Eigen::Index(c) * blockSize_, blockSize_).minCoeff());
    const bool any = gmin_[c] <= gmax_[c];
    double theta = 0;
    if (std::isfinite(mu_[c]) && sums_[c] >= mu_[c] * (1 - kBinding))
      theta = any ? std::max(0.0, -0.5 * (gmin_[c] + gmax_[c])) : mneg;  // best multiplier of a binding cap
    thetaOut_[c] = theta;
    // Violation: |g_k + θ| on the support, max(0, −g_k − θ) off it; the latter's maximum over
    // the block is max(0, max(−g) − θ), support included (there it is ≤ |g_k + θ|).
    if (any) worst = std::max({worst, std::abs(gmin_[c] + theta), std::abs(gmax_[c] + theta)});
    worst = std::max(worst, mneg - theta);
    const double radius = std::isfinite(mu_[c]) ? mu_[c] : sums_[c];
    gap += dsums_[c] + radius * mneg;
    radiusSum += radius;
  }
  nnz_ = m;
  kktScale_ = scale;
  kkt_ = worst / scale;
  gap_ = std::max(0.0, gap);
  relGap_ = radiusSum > 0 ? gap_ / (scale * radiusSum) : 0.0;
  double xq = 0, xg = 0;
  for (int i = 0; i < m; ++i) xq += qw_[cand2_[i]] * x[cand2_[i]], xg += g_[cand2_[i]] * x[cand2_[i]];
  objective_ = 0.5 * xg - 0.5 * xq;
}

// ---------------------------------------------------------------------------------------------
// Entry points

SolverInfo L1BallSolver::solveImpl(const Eigen::Ref<const Eigen::VectorXd>& q, double lambda, const double* mu,
                                   Eigen::Ref<Eigen::VectorXd> x, bool warm) {
  requireReady("L1BallSolver::solve");
  require(q.size() == K_ && x.size() == K_, "L1BallSolver::solve: sizes do not match the problem (K=", K_,
          ", q=", q.size(), ", alpha=", x.size(), ")");
  for (int c = 0; c < groups_; ++c)
    require(!(mu[c] < 0), "L1BallSolver::solve: cap mu must be >= 0 (+inf allowed), got ", mu[c], " for group ", c);
  require(!(lambda < 0), "L1BallSolver::solvePenalized: lambda must be >= 0, got ", lambda);
  iterations_ = fistaIterations_ = nnz_ = fullPricings_ = 0;
  usedFallback_ = false;
  kkt_ = gap_ = relGap_ = objective_ = kktScale_ = 0;
  thetaOut_.setZero();
  if (K_ == 0) return info_ = SolverInfo::Success;
  rho_ = 0;
  nCand_ = 0;
  gFreeValid_ = true;  // F is empty
  resetFreeSet();
  if (excludedCount_ > 0) std::fill(excluded_.begin(), excluded_.end(), 0);
  excludedCount_ = 0;
  bool finite = inputFinite_ && allFinite(q) && std::isfinite(lambda);
  for (int c = 0; c < groups_; ++c) finite = finite && !std::isnan(mu[c]);
  if (!finite) {
    x.setZero();
    return info_ = SolverInfo::InvalidInput;
  }
  for (int c = 0; c < groups_; ++c) mu_[c] = mu[c];
  qw_ = q;
  if (lambda != 0) qw_.array() -= lambda;  // the penalised form is the uncapped one with q − λ1
  qnorm_ = qw_.lpNorm<Eigen::Infinity>();
  scaleSeen_ = 0;

  if (qnorm_ == 0) {
    // q = 0 (and no penalty): f = ½ αᵀQα ≥ 0 = f(0), so zero is the exact answer.
    x.setZero();
    certify(x, true, false);
    return info_ = SolverInfo::Success;
  }
  bool warmOk = false;
  if (warm && allFinite(x)) {
    gFreeValid_ = false;
    warmOk = warmStart(x);
    if (!warmOk) resetFreeSet();
  }
  if (!warmOk) x.setZero();
  SolverInfo status = activeSet(x, warmOk);
  if (status == SolverInfo::Success) {
    certify(x, true, true);  // the last full pricing left g fresh at x
    if (kkt_ <= tol_) return info_ = SolverInfo::Success;
    status = SolverInfo::NumericalIssue;
  }
  if (fallbackIterations_ > 0) {
    // FISTA from the active-set point (feasible), keeping the better of the two.
    usedFallback_ = true;
    fkeep_ = x;
    denseGradient(x);
    const double before = 0.5 * x.dot(g_) - 0.5 * qw_.dot(x);
    fista(x);
    denseGradient(x);
    const double after = 0.5 * x.dot(g_) - 0.5 * qw_.dot(x);
    if (!(after <= before)) x = fkeep_;
  }
  certify(x, false, false);
  return info_ = kkt_ <= tol_ ? SolverInfo::Success : status;
}

SolverInfo L1BallSolver::solve(const Eigen::Ref<const Eigen::VectorXd>& q, double mu, Eigen::Ref<Eigen::VectorXd> alpha,
                               bool warmStart) {
  requireReady("L1BallSolver::solve");
  muIn_.setConstant(mu);
  return solveImpl(q, 0.0, muIn_.data(), alpha, warmStart);
}

SolverInfo L1BallSolver::solve(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& mu,
                               Eigen::Ref<Eigen::VectorXd> alpha, bool warmStart) {
  requireReady("L1BallSolver::solve");
  require(mu.size() == groups_, "L1BallSolver::solve: need one cap per group (", groups_, "), got ", mu.size());
  muIn_ = mu;
  return solveImpl(q, 0.0, muIn_.data(), alpha, warmStart);
}

SolverInfo L1BallSolver::solvePenalized(const Eigen::Ref<const Eigen::VectorXd>& q, double lambda,
                                        Eigen::Ref<Eigen::VectorXd> alpha, bool warmStart) {
  requireReady("L1BallSolver::solvePenalized");
  muIn_.setConstant(kInf);
  return solveImpl(q, lambda, muIn_.data(), alpha, warmStart);
}

double L1BallSolver::objective(const Eigen::Ref<const Eigen::VectorXd>& q,
                               const Eigen::Ref<const Eigen::VectorXd>& alpha) const {
  requireReady("L1BallSolver::objective");
  require(q.size() == K_ && alpha.size() == K_, "L1BallSolver::objective: sizes do not match the problem (K=", K_,
          ")");
  if (!factored_) return 0.5 * alpha.dot(gram_ * alpha) - q.dot(alpha);
  Eigen::VectorXd u(groups_ * nu_);
  for (int c = 0; c < groups_; ++c)
    u.segment(Eigen::Index(c) * nu_, nu_) = dictT_ * alpha.segment(Eigen::Index(c) * atoms_, atoms_);
  return 0.5 * u.dot(window_ * u) - q.dot(alpha);
}

L1BallColumns solveColumns(L1BallSolver& s, const Eigen::Ref<const Eigen::MatrixXd>& q,
                           const Eigen::Ref<const Eigen::VectorXd>& mu, double lambda, const Eigen::MatrixXd* start,
                           bool chain) {
  const Eigen::Index K = s.size(), n = q.cols();
  require(K > 0, "L1BallSolver: call compute() or setDictionary() first");
  require(q.rows() == K, "L1BallSolver: q has ", q.rows(), " rows but the problem has K=", K);
  require(mu.size() == 0 || mu.size() == s.groups(), "L1BallSolver: ", mu.size(), " caps for ", s.groups(),
          " group(s)");
  require(!start || (start->rows() == K && start->cols() == n), "L1BallSolver: start is ", start ? start->rows() : 0,
          "x", start ? start->cols() : 0, ", q is ", K, "x", n);
  // NaN passes: the solver reports non-finite input as SolverInfo::InvalidInput, not an exception.
  for (Eigen::Index c = 0; c < mu.size(); ++c) require(!(mu[c] < 0), "L1BallSolver: mu must be >= 0 (inf allowed)");
  require(!(lambda < 0), "L1BallSolver: lam must be >= 0");
  L1BallColumns out;
  out.alpha = start ? *start : Eigen::MatrixXd::Zero(K, n);
  out.theta.setZero(s.groups(), n);
  out.reports.reserve(std::size_t(n));
  for (Eigen::Index j = 0; j < n; ++j) {
    bool warm = start != nullptr;
    if (!warm && chain && j > 0) {
      out.alpha.col(j) = out.alpha.col(j - 1);
      warm = true;
    }
    auto aj = out.alpha.col(j);
    if (mu.size() == 0)
      s.solvePenalized(q.col(j), lambda, aj, warm);
    else
      s.solve(q.col(j), mu, aj, warm);
    L1BallReport r;
    r.info = s.info();
    r.iterations = s.iterations();
    r.nonZeros = s.nonZeros();
    r.fallback = s.usedFallback();
    r.fallbackIterations = s.fallbackIterationsDone();
    r.kktViolation = s.kktViolation();
    r.dualityGap = s.dualityGap();
    r.relativeGap = s.relativeGap();
    r.objective = s.objectiveValue();
    out.reports.push_back(r);
    out.theta.col(j) = s.capMultipliers();
  }
  return out;
}

GramForm gramForm(const Eigen::Ref<const Eigen::MatrixXd>& A, const Eigen::Ref<const Eigen::MatrixXd>& Y) {
  require(A.rows() == Y.rows(), "gramForm: A is ", A.rows(), "x", A.cols(), " but Y has ", Y.rows(), " rows");
  GramForm g;
  g.Q.noalias() = A.transpose() * A;
  g.q.noalias() = A.transpose() * Y;
  return g;
}

}  // namespace vitrail
