// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/windows.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>

#include "vitrail/model/error.h"

namespace vitrail {

LightSeries::LightSeries(ConstStackView L, const char* who) : frames_(L.count), pixels_(L.size().area()) {
  const int Cl = L.channels;
  // Channels identical to an earlier one share its plane (white light replicated in RGB).
  planeOf_.assign(std::max(Cl, 1), 0);
  std::vector<int> distinct;
  for (int c = 0; c < Cl; ++c) {
    int same = -1;
    for (int d : distinct) {
      bool equal = true;
      for (int p = 0; p < L.count && equal; ++p) {
        const float* f = L.data + p * L.frameStride();
        for (std::int64_t m = 0; m < pixels_ && equal; ++m) equal = f[m * Cl + c] == f[m * Cl + d];
      }
      if (equal) {
        same = d;
        break;
      }
    }
    if (same < 0) {
      planeOf_[c] = int(distinct.size());
      distinct.push_back(c);
    } else {
      planeOf_[c] = planeOf_[same];
    }
  }
  planes_ = int(distinct.size());
  data_.resize(std::size_t(planes_) * pixels_ * frames_);
  for (int pl = 0; pl < planes_; ++pl) {
    const int c = distinct[pl];
    for (int p = 0; p < L.count; ++p) {
      const float* f = L.data + p * L.frameStride();
      for (std::int64_t m = 0; m < pixels_; ++m) {
        const float v = f[m * Cl + c];
        if (!std::isfinite(v))
          throw InvalidArgument(detail::concat(who, ": illumination frame ", p, " has a non-finite value (", v,
                                               ") at light pixel (x=", m % L.width, ", y=", m / L.width,
                                               "), channel ", c, "; illuminations must be finite"));
        data_[(std::size_t(pl) * pixels_ + m) * frames_ + p] = v;
      }
    }
  }
}

WindowGroups::WindowGroups(const BandGeometry& g) {
  const std::int64_t N = g.cameraPixels();
  const int Wc = g.camera().width;
  std::vector<Anchor> anchors(N);
  for (std::int64_t i = 0; i < N; ++i) anchors[i] = g.anchor(int(i % Wc), int(i / Wc));
  pixels_.resize(N);
  std::iota(pixels_.begin(), pixels_.end(), 0);
  std::stable_sort(pixels_.begin(), pixels_.end(), [&](std::int64_t a, std::int64_t b) {
    const Anchor &p = anchors[a], &q = anchors[b];
    return p.y != q.y ? p.y < q.y : p.x < q.x;
  });
  rowStart_.push_back(0);
  for (std::int64_t i = 0; i < N;) {
    std::int64_t j = i;
    const Anchor a = anchors[pixels_[i]];
    while (j < N && anchors[pixels_[j]] == a) ++j;
    if (!groups_.empty() && groups_.back().anchor.y != a.y) rowStart_.push_back(std::int64_t(groups_.size()));
    groups_.push_back({a, i, int(j - i)});
    i = j;
  }
  rowStart_.push_back(std::int64_t(groups_.size()));
  if (groups_.empty()) rowStart_.assign(1, 0);
}

void WindowFit::reserve(int nu, int frames) {
  nu_ = nu;
  frames_ = frames;
  cells_.resize(nu);
  light_.resize(nu);
  ln_.resize(nu, frames);
  lnMasked_.resize(nu, frames);
}

void WindowFit::setWindow(const BandGeometry& g, Anchor a) {
  const int w = g.window();
  n_ = 0;
  for (int i = 0; i < w; ++i)
    for (int j = 0; j < w; ++j) {
      const std::int64_t m = g.lightIndex(a, i, j);
      if (m < 0) continue;
      cells_[n_] = i * w + j;
      light_[n_] = m;
      ++n_;
    }
}

void WindowFit::gatherLight(const LightSeries& light, int plane) {
  for (int k = 0; k < n_; ++k) {
    const float* s = light.series(plane, light_[k]);
    for (int p = 0; p < frames_; ++p) ln_(k, p) = s[p];
  }
  gram_.resize(n_, n_);
  const auto ln = ln_.topRows(n_);
  gram_.setZero();
  gram_.selfadjointView<Eigen::Lower>().rankUpdate(ln);
  gram_.triangularView<Eigen::StrictlyUpper>() = gram_.transpose();
}

void WindowFit::maskedGram(const std::vector<char>& keep) {
  lnMasked_.topRows(n_) = ln_.topRows(n_);
  for (int p = 0; p < frames_; ++p)
    if (!keep[p]) lnMasked_.col(p).head(n_).setZero();
  masked_.resize(n_, n_);
  masked_.setZero();
  masked_.selfadjointView<Eigen::Lower>().rankUpdate(lnMasked_.topRows(n_));
  masked_.triangularView<Eigen::StrictlyUpper>() = masked_.transpose();
}

void WindowFit::project(const Eigen::VectorXd& y, Eigen::VectorXd& b) const {
  b.resize(n_);
  b.noalias() = ln_.topRows(n_) * y;
}

void WindowFit::fromCells(const Eigen::VectorXd& cells, Eigen::VectorXd& x) const {
  x.resize(n_);
  for (int k = 0; k < n_; ++k) x[k] = cells[cells_[k]];
}

void WindowFit::toCells(const Eigen::VectorXd& x, Eigen::VectorXd& cells) const {
  cells.setZero(nu_);
  for (int k = 0; k < n_; ++k) cells[cells_[k]] = x[k];
}

void WindowFit::scatter(const Eigen::VectorXd& x, float* row) const {
  std::fill(row, row + nu_, 0.f);
  for (int k = 0; k < n_; ++k) row[cells_[k]] = float(x[k]);
}

// Cells off the light plane stay 0: no light arrives there, so no atom mass can explain data.
void gatherWindow(const LightSeries& light, int plane, const BandGeometry& g, int ax, int ay, int w,
                  Eigen::MatrixXd& ln) {
  const int h = w / 2, P = light.frames();
  ln.setZero(w * w, P);
  for (int i = 0; i < w; ++i)
    for (int j = 0; j < w; ++j) {
      const int u = ax - h + j, v = ay - h + i;
      if (u < 0 || v < 0 || u >= g.light().width || v >= g.light().height) continue;
      const float* s = light.series(plane, std::int64_t(v) * g.light().width + u);
      for (int p = 0; p < P; ++p) ln(i * w + j, p) = s[p];
    }
}

int resolvedDirections(const LightSeries& light, const BandGeometry& g, double relativeEigenvalue) {
  const int w = g.window(), h = w / 2, W = g.light().width, H = g.light().height;
  const int spanX = std::max(1, W - 2 * h), spanY = std::max(1, H - 2 * h);
  const int gx = std::min(5, spanX), gy = std::min(5, spanY);
  std::vector<int> counts;
  Eigen::MatrixXd ln;
  for (int plane = 0; plane < light.planes(); ++plane)
    for (int a = 0; a < gy; ++a)
      for (int b = 0; b < gx; ++b) {
        const int ax = std::min(W - 1, h + int((b + 0.5) * spanX / gx));
        const int ay = std::min(H - 1, h + int((a + 0.5) * spanY / gy));
        gatherWindow(light, plane, g, ax, ay, w, ln);
        const Eigen::MatrixXd gram = ln * ln.transpose();
        const Eigen::VectorXd ev = Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(gram, Eigen::EigenvaluesOnly).eigenvalues();
        const double top = ev.maxCoeff();
        counts.push_back(top > 0 ? int((ev.array() >= relativeEigenvalue * top).count()) : 0);
      }
  auto mid = counts.begin() + std::ptrdiff_t(counts.size() / 2);
  std::nth_element(counts.begin(), mid, counts.end());
  return *mid;
}

ObservationGaps gatherObservation(ConstStackView Y, int px, int py, int c, float saturation, Eigen::VectorXd& y,
                                  std::vector<char>& usable) {
  const int P = Y.count;
  y.resize(P);
  usable.resize(std::size_t(P));
  ObservationGaps gaps;
  for (int p = 0; p < P; ++p) {
    const float v = Y.at(p, py, px, c);
    const bool ok = usableObservation(v, saturation);
    usable[std::size_t(p)] = ok;
    if (!ok) ++(std::isfinite(v) ? gaps.saturated : gaps.nonFinite);
    y[p] = ok ? double(v) : 0.0;
  }
  return gaps;
}

double conditionLowerBound(const Eigen::MatrixXd& gram) {
  if (gram.rows() == 0) return 1;
  const Eigen::LLT<Eigen::MatrixXd> chol(gram);
  if (chol.info() != Eigen::Success) return kSingularCondition;
  const Eigen::VectorXd r = chol.matrixLLT().diagonal();
  const double lo = r.minCoeff(), hi = r.maxCoeff();
  return lo > 0 ? std::min(kSingularCondition, hi / lo) : kSingularCondition;
}

WindowJudgement judgeWindow(const Eigen::MatrixXd& ln, const std::vector<int>& frames, const Eigen::MatrixXd* full) {
  std::vector<int> lit;
  for (int i = 0; i < int(ln.rows()); ++i)
    if (ln.row(i).squaredNorm() > 0) lit.push_back(i);
  WindowJudgement out;
  if (lit.empty() || frames.empty()) return out;
  const std::int64_t n = std::int64_t(lit.size()), P = std::int64_t(frames.size());
  // More frames than lit cells: the cells' Gram (its rank is what P resolves); else the frames'.
  const bool cellSide = n <= P;
  Eigen::MatrixXd a, gram;
  if (cellSide && full && P == ln.cols()) {
    gram.resize(n, n);  // every frame distinct: the lit block of ln lnᵀ
    for (std::int64_t j = 0; j < n; ++j)
      for (std::int64_t i = 0; i < n; ++i) gram(i, j) = (*full)(lit[std::size_t(i)], lit[std::size_t(j)]);
  } else {
    a.resize(n, P);
    for (std::int64_t i = 0; i < n; ++i)
      for (std::int64_t p = 0; p < P; ++p) a(i, p) = ln(lit[std::size_t(i)], frames[std::size_t(p)]);
    gram = cellSide ? Eigen::MatrixXd(a * a.transpose()) : Eigen::MatrixXd(a.transpose() * a);
  }
  out.condition = conditionLowerBound(gram);
  // 1ᵀ A (AᵀA + λ)⁻¹ Aᵀ 1 = 1ᵀ AAᵀ (AAᵀ + λ)⁻¹ 1 = n − λ 1ᵀ (AAᵀ + λ)⁻¹ 1.
  const double lambda = 1e-4 * gram.trace();
  Eigen::MatrixXd shifted = gram;
  shifted.diagonal().array() += lambda;
  const Eigen::LLT<Eigen::MatrixXd> chol(shifted);
  if (chol.info() != Eigen::Success || !(lambda > 0)) return out;
  double seen;
  if (cellSide) {
    const Eigen::VectorXd ones = Eigen::VectorXd::Ones(n);
    seen = 1 - lambda * ones.dot(chol.solve(ones)) / double(n);
  } else {
    const Eigen::VectorXd b = a.colwise().sum().transpose();
    seen = b.dot(chol.solve(b)) / double(n);
  }
  out.uniformSeen = std::clamp(seen, 0.0, 1.0);
  return out;
}

}  // namespace vitrail
