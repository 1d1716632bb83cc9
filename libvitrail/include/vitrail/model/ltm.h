// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The banded light transport matrix (eq. 1, y = T ℓ) and its metadata.
///
/// An `Ltm` stores, for every camera pixel n and output channel c, the weights \f$ \tau_n \f$
/// of its `w × w` window (eq. 5). Per-channel LTMs (eqs. 7, 10, 11) read light channel c for
/// output channel c; colour-coupled LTMs (eq. 12) read every light channel for every output
/// channel, so they hold `C` input slots per output channel.
///
/// Two storage kinds:
///  - *banded*: the band, `[H_c][W_c][C][S][w][w]` float32, S = 1 (per channel) or C
///    (coupled). Weights of window cells outside the light plane are structural zeros, kept at 0.
///  - *coded* (eqs. 8, 10, 11): every row (pixel, channel, slot) is a short list of terms
///    `weight × atom`, each atom a `w_d × w_d` unit-mass kernel of a shared dictionary placed at
///    the window's centre translated by (dx, dy) cells (surface irregularities, eq. 11). Row
///    = $ \sum_t 	ext{weight}_t\, 	ext{shift}_{dx_t, dy_t}(D_{k_t}) $; the LTM's window w
///    must hold every shifted atom: $ w \ge w_d + 2 \max(|dx|, |dy|) $. Cells a shifted
///    atom puts outside the light plane are structural zeros: relighting reads no light there
///    and decoding drops them.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <variant>
#include <vector>

#include "vitrail/model/geometry.h"

namespace vitrail {

/// A metadata value: integer, real or text (maps to typed OpenEXR attributes).
using MetaValue = std::variant<std::int64_t, double, std::string>;
/// Provenance and diagnostics of an LTM: method, P, flags, library version, ...
using Metadata = std::map<std::string, MetaValue>;

/// How an LTM stores its rows.
enum class LtmKind {
  Banded,  ///< dense w×w weights per row
  Coded,   ///< sparse codes against a shared dictionary
};

/// The atoms a coded LTM refers to, shared (immutable) between LTMs and tiles: K
/// non-negative, unit-mass `window × window` kernels.
struct AtomSet {
  int count = 0;             ///< K
  int window = 0;            ///< w_d (odd)
  std::vector<float> atoms;  ///< `[K][w_d][w_d]`
  Metadata metadata;         ///< the dictionary's provenance
  const float* atom(int k) const { return atoms.data() + std::size_t(k) * window * window; }
  /// 	hrow InvalidArgument if sizes disagree, the window is not odd, or an atom is negative or not finite.
  void validate() const;
};

/// One term of a coded row: `weight × atom`, translated by (dx, dy) window cells.
struct CodeTerm {
  std::uint16_t atom = 0;
  std::int8_t dx = 0;
  std::int8_t dy = 0;
  float weight = 0.f;
};

/// How an LTM's output channels read the light's channels.
enum class Coupling {
  PerChannel,  ///< output channel c reads light channel c (eqs. 7, 10, 11)
  Coupled,     ///< every output channel reads all light channels (eq. 12)
};

/// \brief A banded light transport matrix at camera resolution.
class Ltm {
 public:
  Ltm() = default;

  /// Builds an LTM from its band, laid out `[H_c][W_c][C][S][w][w]` (see file comment).
  /// Weights on structural zeros (window cells outside the light plane) must be 0.
  /// \throw InvalidArgument if the size does not match, a weight is not finite, or a
  ///        structural zero holds a non-zero weight.
  static Ltm fromBand(const BandGeometry& geometry, int channels, std::vector<float> band,
                      Coupling coupling = Coupling::PerChannel);
  /// An all-zero LTM, to be filled through `weights()`.
  static Ltm zeros(const BandGeometry& geometry, int channels, Coupling coupling = Coupling::PerChannel);
  /// Builds a coded LTM: row r = ((y W_c + x) C + c) S + s holds terms
  /// `[rowStart[r], rowStart[r+1])`. `geometry.window()` must hold every shifted atom.
  /// 	hrow InvalidArgument naming the row and term that is inconsistent (atom index out of
  ///        range, shift too large, non-finite or negative weight, bad rowStart).
  static Ltm fromCodes(const BandGeometry& geometry, int channels, std::shared_ptr<const AtomSet> atoms,
                       std::vector<std::uint64_t> rowStart, std::vector<CodeTerm> terms,
                       Coupling coupling = Coupling::PerChannel);

  LtmKind kind() const { return kind_; }
  /// The decoded, banded form (a copy for banded LTMs).
  Ltm decode() const;
  /// Row (x, y, c, s) as ν weights `[w][w]` into `dst`: the band's row, or the row's codes
  /// decoded, cells a shifted atom puts outside the light plane dropped (as `decode`).
  void decodeRow(int x, int y, int c, int s, float* dst) const;

  const BandGeometry& geometry() const { return geometry_; }
  int channels() const { return channels_; }
  Coupling coupling() const { return coupling_; }
  /// Input slots per output channel: 1 (per channel) or C (coupled).
  int slots() const { return coupling_ == Coupling::Coupled ? channels_ : 1; }
  /// Floats per camera pixel and output channel: S ν.
  int rowLength() const { return slots() * geometry_.nu(); }

  /// The band, `[H_c][W_c][C][S][w][w]` (banded LTMs; `decode()` a coded one first).
  const std::vector<float>& band() const { return band_; }
  /// Weights of pixel (x, y), output channel c: S ν floats, `[S][w][w]`.
  const float* weights(int x, int y, int c) const { return band_.data() + offset(x, y, c); }
  float* weights(int x, int y, int c) { return band_.data() + offset(x, y, c); }

  Metadata& metadata() { return metadata_; }
  const Metadata& metadata() const { return metadata_; }

  /// OCIO name of the colour space the weights were measured in; "" when not recorded (an LTM
  /// made in memory: files then say "Linear Rec.709" unless the metadata entry `color_space`
  /// names one). `loadLtm` sets it from the file's `vitrail:colorSpace`; `saveLtm` writes it.
  const std::string& colorSpace() const { return colorSpace_; }
  void setColorSpace(std::string name) { colorSpace_ = std::move(name); }

  /// Coded LTMs: the shared atoms, and the terms of row (x, y, c, s).
  const AtomSet& atoms() const { return *atoms_; }
  const std::shared_ptr<const AtomSet>& atomSet() const { return atoms_; }
  std::size_t rowIndex(int x, int y, int c, int s = 0) const {
    return ((std::size_t(y) * geometry_.camera().width + x) * channels_ + c) * slots() + s;
  }
  const CodeTerm* termsBegin(std::size_t row) const { return terms_.data() + rowStart_[row]; }
  const CodeTerm* termsEnd(std::size_t row) const { return terms_.data() + rowStart_[row + 1]; }
  const std::vector<CodeTerm>& terms() const { return terms_; }
  const std::vector<std::uint64_t>& rowStarts() const { return rowStart_; }
  /// Offset of shifted atoms in the window: (w - w_d) / 2.
  int atomOffset() const { return atoms_ ? (geometry_.window() - atoms_->window) / 2 : 0; }

  /// Number of non-zero weights (banded) or code terms (coded): a measure of model size.
  std::int64_t nonZeros() const;
  /// Bytes the model takes in memory (band, or codes plus row index; atoms not counted).
  std::size_t bandBytes() const {
    return band_.size() * sizeof(float) + terms_.size() * sizeof(CodeTerm) + rowStart_.size() * sizeof(std::uint64_t);
  }

 private:
  std::size_t offset(int x, int y, int c) const {
    return ((std::size_t(y) * geometry_.camera().width + x) * channels_ + c) * std::size_t(rowLength());
  }
  BandGeometry geometry_;
  int channels_ = 0;
  Coupling coupling_ = Coupling::PerChannel;
  LtmKind kind_ = LtmKind::Banded;
  std::vector<float> band_;
  std::shared_ptr<const AtomSet> atoms_;
  std::vector<std::uint64_t> rowStart_;
  std::vector<CodeTerm> terms_;
  Metadata metadata_;
  std::string colorSpace_;
};

/// Sets to zero every weight of `ltm` that falls on a structural zero (outside the light plane).
void clearStructuralZeros(Ltm& ltm);

}  // namespace vitrail
