// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Building blocks shared by the per-pixel recoveries (eqs. 7, 10, 11, 12): the light
/// as per-pixel time series, camera pixels grouped by window, and one window's \f$ L_n \f$.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "vitrail/model/geometry.h"
#include "vitrail/model/image.h"

namespace vitrail {

/// The illumination stack reorganised as one time series of P values per light pixel and
/// distinct light plane: `[plane][m][p]`. Light channels that are exactly equal (white
/// patterns replicated in RGB) collapse to one plane, so their Grams are shared.
class LightSeries {
 public:
  /// \throw InvalidArgument naming the frame, pixel and channel of a non-finite value.
  LightSeries(ConstStackView L, const char* who);
  int planes() const { return planes_; }
  int frames() const { return frames_; }
  /// Light plane read by channel c (c may exceed the light's channel count for white light).
  int planeOf(int c) const { return planeOf_[std::size_t(c) < planeOf_.size() ? c : 0]; }
  const float* series(int plane, std::int64_t m) const {
    return data_.data() + (std::size_t(plane) * pixels_ + std::size_t(m)) * frames_;
  }

 private:
  int planes_ = 0, frames_ = 0;
  std::int64_t pixels_ = 0;
  std::vector<int> planeOf_;
  std::vector<float> data_;
};

/// Camera pixels that share a window (the same anchor), ordered by anchor row then column,
/// so that a row of groups is a natural unit of parallel work with warm starts along it.
struct WindowGroup {
  Anchor anchor;
  std::int64_t first = 0;  ///< index into the sorted pixel list
  int count = 0;
};

class WindowGroups {
 public:
  explicit WindowGroups(const BandGeometry& g);
  std::int64_t rowCount() const { return std::int64_t(rowStart_.size()) - 1; }
  /// The groups of anchor row r.
  struct Range {
    const WindowGroup* b;
    const WindowGroup* e;
    const WindowGroup* begin() const { return b; }
    const WindowGroup* end() const { return e; }
  };
  Range row(std::int64_t r) const { return {groups_.data() + rowStart_[r], groups_.data() + rowStart_[r + 1]}; }
  /// Flat camera index (y W_c + x) of the k-th pixel of a group.
  std::int64_t pixel(const WindowGroup& grp, int k) const { return pixels_[grp.first + k]; }
  std::int64_t groupCount() const { return std::int64_t(groups_.size()); }

 private:
  std::vector<std::int64_t> pixels_;
  std::vector<WindowGroup> groups_;
  std::vector<std::int64_t> rowStart_;
};

/// Pixel (px, py), channel c of the observations as y (P values, non-finite ones as 0) and
/// `finite` (1 where the frame is usable). Returns whether every frame is.
bool gatherObservation(ConstStackView Y, int px, int py, int c, Eigen::VectorXd& y, std::vector<char>& finite);

/// L_n for a window of width w centred on light pixel (ax, ay): w² × P, the rows of cells
/// outside the light plane left at zero.
void gatherWindow(const LightSeries& light, int plane, const BandGeometry& g, int ax, int ay, int w,
                  Eigen::MatrixXd& ln);

/// How many directions of the light the data resolve: the eigenvalues of the window Grams
/// L_n L_nᵀ at or above (1%)² of the largest (a 1% noise floor), median over up to 25 interior
/// windows of every plane. Controlled patterns resolve min(P, ν); natural light far fewer, its
/// frames repeating one scene (measured: 16–21 of 105 sky frames behind a window).
int resolvedDirections(const LightSeries& light, const BandGeometry& g);

/// One window's measurement matrix \f$ L_n \f$ (its on-plane cells × P) and Gram, in double.
class WindowFit {
 public:
  void reserve(int nu, int frames);
  /// Selects the cells of the window around `a` that lie on the light plane.
  void setWindow(const BandGeometry& g, Anchor a);
  int size() const { return n_; }
  /// Window-cell index (0..ν-1) of variable k.
  int cell(int k) const { return cells_[k]; }
  /// Light index of variable k.
  std::int64_t lightIndex(int k) const { return light_[k]; }
  /// Gathers \f$ L_n \f$ from `plane` and forms \f$ G = L_n L_n^\top \f$.
  void gatherLight(const LightSeries& light, int plane);
  const Eigen::MatrixXd& gram() const { return gram_; }
  /// \f$ L_n \f$, n × P.
  Eigen::Ref<const Eigen::MatrixXd> measurement() const { return ln_.topRows(n_); }
  /// Gram over the frames with `keep[p]` set (for pixels with missing observations).
  void maskedGram(const std::vector<char>& keep);
  const Eigen::MatrixXd& maskedGramMatrix() const { return masked_; }
  /// b = L_n y.
  void project(const Eigen::VectorXd& y, Eigen::VectorXd& b) const;
  /// Copies a window-cell vector (ν) to variables (n) and back.
  void fromCells(const Eigen::VectorXd& cells, Eigen::VectorXd& x) const;
  void toCells(const Eigen::VectorXd& x, Eigen::VectorXd& cells) const;
  /// Writes variables into a ν-float weight row, structural zeros as 0.
  void scatter(const Eigen::VectorXd& x, float* row) const;

 private:
  int nu_ = 0, n_ = 0, frames_ = 0;
  std::vector<int> cells_;
  std::vector<std::int64_t> light_;
  Eigen::MatrixXd ln_, gram_, masked_, lnMasked_;
};

}  // namespace vitrail
