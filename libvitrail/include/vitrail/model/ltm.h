// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The banded light transport matrix (eq. 1, y = T ℓ) and its metadata.
///
/// An `Ltm` stores, for every camera pixel n and output channel c, the weights \f$ \tau_n \f$
/// of its `w × w` window (eq. 5). Per-channel LTMs (eqs. 7, 10, 11) read light channel c for
/// output channel c; colour-coupled LTMs (eq. 12) read every light channel for every output
/// channel, so they hold `C` input slots per output channel.
///
/// Band layout: `[H_c][W_c][C][S][w][w]` float32, S = 1 (per channel) or C (coupled). The
/// weights of window cells outside the light plane are structural zeros and are kept at 0.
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

  const BandGeometry& geometry() const { return geometry_; }
  int channels() const { return channels_; }
  Coupling coupling() const { return coupling_; }
  /// Input slots per output channel: 1 (per channel) or C (coupled).
  int slots() const { return coupling_ == Coupling::Coupled ? channels_ : 1; }
  /// Floats per camera pixel and output channel: S ν.
  int rowLength() const { return slots() * geometry_.nu(); }

  /// The band, `[H_c][W_c][C][S][w][w]`.
  const std::vector<float>& band() const { return band_; }
  /// Weights of pixel (x, y), output channel c: S ν floats, `[S][w][w]`.
  const float* weights(int x, int y, int c) const { return band_.data() + offset(x, y, c); }
  float* weights(int x, int y, int c) { return band_.data() + offset(x, y, c); }

  Metadata& metadata() { return metadata_; }
  const Metadata& metadata() const { return metadata_; }

  /// Number of non-zero weights (a measure of model size).
  std::int64_t nonZeros() const;
  /// Bytes the band takes in memory.
  std::size_t bandBytes() const { return band_.size() * sizeof(float); }

 private:
  std::size_t offset(int x, int y, int c) const {
    return ((std::size_t(y) * geometry_.camera().width + x) * channels_ + c) * std::size_t(rowLength());
  }
  BandGeometry geometry_;
  int channels_ = 0;
  Coupling coupling_ = Coupling::PerChannel;
  std::vector<float> band_;
  Metadata metadata_;
};

/// Sets to zero every weight of `ltm` that falls on a structural zero (outside the light plane).
void clearStructuralZeros(Ltm& ltm);

}  // namespace vitrail
