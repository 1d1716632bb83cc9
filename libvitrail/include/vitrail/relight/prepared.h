// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Fast repeated relighting: an LTM converted once into the layout cheapest per frame.
///
/// `relight()` (relight.h) reads the LTM as it is stored. When the same LTM is relit many times
/// (a Blender viewport, an animation), it pays to convert it once. `PreparedRelighter` holds one
/// of these per-frame layouts, chosen by a cost model (`RelightPath::Auto`) or by the caller:
///
///  - `Codes`: the coded rows as stored (s terms of w_d² multiply-adds a row): the reference.
///  - `Band`: the decoded band, float32, float16 or int8: ν multiply-adds a row. Rows are stored
///    grouped by anchor (camera pixels whose windows coincide are contiguous: 16 pixels × C
///    channels when the camera is 4× finer than the light), so a frame gathers each light window
///    once into registers and streams the rows that read it; the frame cost is the bytes of the
///    rows. A group keeps only the cells one of its rows weighs (the union of their supports,
///    cells off the light plane dropped): exact, and often far fewer than ν cells for coded LTMs.
///  - `Planes` (coded LTMs): per-atom pre-filtered light planes \f$ A_k = D_k \star \ell \f$ at
///    light resolution (one GEMM per frame, K_used w_d² H_l W_l multiply-adds per light channel),
///    then \f$ y[n] = \sum_t \alpha_t A_{k_t}[\text{anchor}_n + \text{shift}_t] \f$: s reads a row.
///    Wins when the light is small and rows have many terms.
///  - `Basis` (lossy, only with a tolerance): rows projected on the r leading principal
///    directions V of the LTM's rows (estimated from a sample of rows), \f$ \hat\tau_n = c_n V \f$.
///    Per frame one GEMM B = windows × Vᵀ (ν r a light pixel), then r multiply-adds a row.
///    r is the smallest rank whose estimated relative error \f$ \|T - \hat T\|_F / \|T\|_F \f$
///    stays within `basisTolerance` (reported: `basisRank()`, `basisError()`).
///
/// Float16 stores band weights or basis coefficients in IEEE half precision (relative rounding
/// error ≤ 2⁻¹¹ per weight; accumulation stays float32); light and planes stay float32.
/// Int8 (band path only) stores each row as 8-bit codes on the row's own affine grid:
/// \f$ \hat w_i = \ell_r + \sigma_r q_i \f$ with \f$ \ell_r = \min(0, \min_i w_i) \f$,
/// \f$ \sigma_r = (\max(0, \max_i w_i) - \ell_r)/255 \f$, so \f$ |\hat w_i - w_i| \le
/// (\max - \ell_r)/510 \f$ (2⁻⁸·⁹⁹ of the row's range; for the usual non-negative rows, of the
/// row's largest weight, and zero weights stay exactly zero). One byte a weight plus 4 (8 with
/// negative weights) a row. Codes and planes ignore the precision (they keep float32 terms).
///
/// Windows whose anchor lies outside the light plane (only with affine maps) are kept as
/// decoded rows and evaluated cell by cell, exactly as `relight()` does.
///
/// A `PreparedRelighter` is immutable after construction but keeps per-frame scratch buffers:
/// `relight()` calls on one object are serialised (a mutex); use one object per thread to
/// relight concurrently.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"

namespace vitrail {

/// Per-frame layouts of a prepared LTM (see the file comment).
enum class RelightPath { Auto, Codes, Band, Planes, Basis };
/// Storage precision of band weights and basis coefficients.
enum class RelightPrecision { Float32, Float16, Int8 };

/// Name of a path ("auto", "codes", "band", "planes", "basis") and back.
const char* relightPathName(RelightPath path);
/// \throw InvalidArgument naming the accepted names.
RelightPath relightPathFromName(const std::string& name);
/// Name of a precision ("float32", "float16", "int8") and back (also "f32", "f16", "half").
const char* relightPrecisionName(RelightPrecision precision);
/// \throw InvalidArgument naming the accepted names.
RelightPrecision relightPrecisionFromName(const std::string& name);

/// Options of `PreparedRelighter`.
struct PreparedRelightOptions {
  RelightPath path = RelightPath::Auto;
  /// Float16 by default: the band and basis weights to half precision (relative error ≤ 2⁻¹¹
  /// of |T| ℓ, about 100 dB), which is what 30 frames a second of a 1 Mpx window needs on two
  /// cores (measured idle: 25–29 ms against 35–40 ms in float32); Float32 is exact, Int8 the
  /// fastest (17–21 ms, 75 dB).
  RelightPrecision precision = RelightPrecision::Float16;
  /// Largest relative error ||T − T̂||_F / ||T||_F the lossy `Basis` path may introduce; 0 keeps
  /// `Auto` to the exact paths (and forbids `Basis`).
  double basisTolerance = 0;
  /// Light channels the cost model plans for (1 = grey light; 0 = the LTM's channel count).
  int lightChannels = 0;
  /// Threads per frame (0 = every core).
  int threads = 0;
};

/// Estimated seconds per frame of each path (infinity where the path does not apply), from
/// operation counts and memory traffic with constants typical of an AVX2 core (the band estimate
/// assumes full ν-cell rows: an upper bound when groups keep fewer cells).
struct RelightCosts {
  double codes = 0, band = 0, planes = 0, basis = 0;
  double of(RelightPath p) const;
};

/// \brief An LTM converted once for fast repeated relighting, y = T ℓ.
class PreparedRelighter {
 public:
  /// Prepares `ltm` (which need not outlive the relighter).
  /// \throw InvalidArgument if the path does not apply (Planes on a banded LTM, Basis without
  ///        a tolerance, Int8 on the basis path) or an option is out of range.
  explicit PreparedRelighter(const Ltm& ltm, const PreparedRelightOptions& options = {});
  ~PreparedRelighter();
  PreparedRelighter(PreparedRelighter&&) noexcept;
  PreparedRelighter& operator=(PreparedRelighter&&) noexcept;

  /// Writes y = T ℓ into `out` (`(H_c, W_c, C)`); the light follows relight.h's rules.
  /// \throw InvalidArgument naming the mismatched size or channel count.
  void relight(ConstImageView light, ImageView out) const;
  /// Returns y = T ℓ as a new image.
  Image relight(ConstImageView light) const;

  RelightPath path() const;
  RelightPrecision precision() const;
  /// Bytes of the prepared per-frame layout (band, coefficients, terms, tables).
  std::size_t bytes() const;
  /// Cost-model estimates for every path (the basis estimate uses the rank the tolerance gives,
  /// or ν/4 when none was computed).
  const RelightCosts& costs() const;
  /// Basis path: rank r, and the estimated relative error ||T − T̂||_F/||T||_F (0 otherwise).
  int basisRank() const;
  double basisError() const;
  /// One-line description: path, precision, bytes, rank.
  std::string describe() const;

  const BandGeometry& geometry() const;
  int channels() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace vitrail
