// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Building blocks shared by the per-pixel recoveries (eqs. 7, 10, 11, 12): the light
/// as per-pixel time series, camera pixels grouped by window, and one window's \f$ L_n \f$.
#pragma once

#include <Eigen/Core>
#include <cmath>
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

/// Why some of a pixel's frames are left out of its fit.
struct ObservationGaps {
  int nonFinite = 0;  ///< NaN or ±inf: a dead pixel, a masked region
  int saturated = 0;  ///< at or above the saturation level: the value says only "at least this"
  bool any() const { return nonFinite + saturated > 0; }
};

/// Whether an observation enters a fit: finite and below the saturation level.
inline bool usableObservation(float v, float saturation) { return std::isfinite(v) && v < saturation; }

/// Pixel (px, py), channel c of the observations as y (P values, unusable ones as 0) and
/// `usable` (1 where the frame enters the fit; see `usableObservation`, and `saturationLevel`
/// in recovery/banded.h for the level, +inf for none).
ObservationGaps gatherObservation(ConstStackView Y, int px, int py, int c, float saturation, Eigen::VectorXd& y,
                                  std::vector<char>& usable);

/// Condition number reported for a window some of whose directions are never lit (and the
/// upper end of every estimate).
constexpr double kSingularCondition = 1e30;

/// A lower bound on κ(A) from the Gram G = AᵀA: max r_ii / min r_ii of its Cholesky factor R
/// (κ(A) = κ(R), whose diagonal holds its eigenvalues): a quarter of an eigendecomposition's
/// cost, never over-stating; kSingularCondition when G is not numerically positive definite.
double conditionLowerBound(const Eigen::MatrixXd& gram);

/// Condition number of L_n above which eq. (7) flags a window ill-conditioned: 0.1 % noise may
/// then reach the size of the signal (measured: natural light, P = 104 > ν, 3.9 dB).
constexpr double kIllConditionedWindow = 1e3;
/// The same for the dictionary recoveries (eqs. 10–12), whose cone tolerates far worse: under
/// real-sky frames windows reach 1e4 while eq. (10) relights at 21–23 dB; every case measured
/// that fell below 5 dB was above 1e5 or flagged by kUniformLightUnseen (docs/decisions.md,
/// "Stability flags").
constexpr double kIllConditionedCodes = 1e5;

/// Below this share of uniform light resolved (see WindowJudgement) a window's transmittance is
/// flagged as left to the prior.
constexpr double kUniformLightUnseen = 0.5;

/// What a window's light can determine, judged on its lit rows and distinct frames.
struct WindowJudgement {
  /// Lower bound on κ(L_n) (conditionLowerBound of the smaller Gram).
  double condition = kSingularCondition;
  /// Share of the uniform light over the lit cells (the floodlight, 1) in the directions the
  /// frames resolve above a (1 %)² energy floor: Σ s_i²/(s_i² + λ) (u_iᵀ1)² / n, λ = 10⁻⁴ tr G.
  /// Non-negative unit-mass atoms make a code's l1 norm the pixel's transmittance, which is what
  /// uniform light measures: positive light always shows it (≈ 1); a few zero-mean patterns
  /// hardly do, and then nothing but the prior bounds the codes' mass (measured: ≤ 0.1 where
  /// eq. 10 relit below 0 dB).
  double uniformSeen = 0;
};

/// Judges the window whose measurement matrix is `ln` (rows: window cells, stacked over slots;
/// columns: frames) on its lit rows and the frames in `frames` (distinct ones: a repeat adds
/// nothing), from the smaller of its two Grams. `gram`, when given, is ln lnᵀ: with every frame
/// distinct its lit block is the cells' Gram, and no product is formed again.
WindowJudgement judgeWindow(const Eigen::MatrixXd& ln, const std::vector<int>& frames,
                            const Eigen::MatrixXd* gram = nullptr);

/// L_n for a window of width w centred on light pixel (ax, ay): w² × P, the rows of cells
/// outside the light plane left at zero.
void gatherWindow(const LightSeries& light, int plane, const BandGeometry& g, int ax, int ay, int w,
                  Eigen::MatrixXd& ln);

/// How many directions of the light the data resolve: the eigenvalues of the window Grams
/// L_n L_nᵀ at or above (1%)² of the largest (a 1% noise floor), median over up to 25 interior
/// windows of every plane. Controlled patterns resolve min(P, ν); natural light far fewer, its
/// frames repeating one scene (measured: 16–21 of 105 sky frames behind a window).
/// `relativeEigenvalue` moves the floor (1e-2: directions above a tenth of the strongest's scale).
int resolvedDirections(const LightSeries& light, const BandGeometry& g, double relativeEigenvalue = 1e-4);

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
