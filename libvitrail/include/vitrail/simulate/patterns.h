// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Controlled illumination ensembles L (eq. 2): the patterns a projector shows behind the
///        glass during a one-off acquisition (Sec. IV) or a simulated one (Sec. VII-A).
///
/// Every kind returns a `(P, H_l, W_l, C)` stack, deterministic in `seed` (counter-based draws,
/// see `CounterRng` in noise.h: identical on every platform and for any thread count).
///
///  - `Gaussian`: i.i.d. N(0, 1) — the ensemble the paper simulates with ("a gaussian random
///    ensemble", Sec. VII-A; Figs. 10, 13, 14). Not physically realisable: a projector cannot emit
///    negative light (a real set-up would show a positive offset pattern and subtract a floodlit
///    frame, or the positive and negative parts separately).
///  - `Uniform`: i.i.d. uniform on [0, 1] (float32 rounding may give exactly 1).
///  - `Bernoulli`: i.i.d. {0, 1} with p = ½.
///  - `Hadamard`: scrambled Hadamard patterns. Let n be the smallest power of two ≥ M = H_l W_l and
///    H the Sylvester Hadamard matrix of order n, \f$ H_{rc} = (-1)^{\mathrm{popcount}(r \wedge c)} \f$.
///    Frame p uses row \f$ \rho(p) \f$, where ρ is a seeded random ordering of the rows 1 … n−1
///    (the all-ones row 0 is skipped; it comes last, as the n-th frame, only when count = n), and
///    light pixel m (row-major) uses column π(m) for a seeded random permutation π of 0 … n−1;
///    values are mapped to {0, 1} by (1 + H)/2. The row ordering matters: consecutive Sylvester
///    rows 1 … P only involve the low bits of the column index, which would give many light
///    pixels identical pattern sequences. When M = n the ±1 rows are exactly orthogonal.
///    Requires count ≤ n.
///
/// With C > 1 the same (white) pattern is replicated in every channel, unless
/// `independentChannels` is set, in which case each channel is drawn independently (for
/// Hadamard: its own row ordering and column permutation).
#pragma once

#include <cstdint>
#include <string>

#include "vitrail/model/image.h"

namespace vitrail {

/// Kinds of controlled illumination ensembles (see the file comment).
enum class PatternKind {
  Gaussian,   ///< i.i.d. N(0, 1), the paper's simulated ensemble (not physically realisable)
  Uniform,    ///< i.i.d. uniform on [0, 1]
  Bernoulli,  ///< i.i.d. {0, 1}, p = ½
  Hadamard,   ///< scrambled Sylvester Hadamard rows mapped to {0, 1}
};

/// Lower-case name of a kind ("gaussian", "uniform", "bernoulli", "hadamard").
const char* patternKindName(PatternKind kind);

/// The Hadamard order used for M light pixels: the smallest power of two ≥ M.
/// \throw InvalidArgument if M < 1 or the order would exceed 2^31.
std::int64_t hadamardOrder(std::int64_t lightPixels);

/// \brief Makes `count` patterns of size `light`, `(count, H_l, W_l, channels)`.
/// \throw InvalidArgument naming the bad argument: count < 1, a non-positive light size,
///        channels < 1, or (Hadamard) count greater than the order n.
ImageStack makePatterns(PatternKind kind, int count, Size2 light, int channels, std::uint64_t seed,
                        bool independentChannels = false, int threads = 0);

}  // namespace vitrail
