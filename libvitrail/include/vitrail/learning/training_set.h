// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The pooling step of Algorithm 1 (Fig. 7): LTFs → largest connected components →
///        translated copies → the training container B.
///
/// For every pixel, channel (and, for colour-coupled LTMs, every input slot) of the given LTMs,
/// the `w × w` light transport function (LTF) \f$ \tau_n \f$ is processed as follows:
///  1. **Skip** it if it is empty or near zero: its peak is not finite, or is at most
///     `emptyThreshold` × the largest peak over all the LTFs given.
///  2. **Segment**: cells at or above `threshold` × the LTF's own peak are foreground; the
///     largest connected component of the foreground (8-connectivity by default, 4 on request;
///     largest = most cells, ties broken by mass) is kept with its weights, every other cell
///     is zeroed. This keeps the volume-scattering lobe and drops noise and stray specks.
///  3. **Border**: an LTF whose kept component touches the edge of the light plane (a cell
///     whose 4-neighbour is a structural zero) may have been cut by that edge, not by the
///     material: it is skipped (`keepBorder` keeps it).
///  4. **Support**: the component's spatial extent is the larger side of its bounding box; the
///     material's support v is the `supportPercentile` quantile of the extents (a high
///     percentile rather than the maximum, so that a few outliers do not set it).
///  5. **Translate**: the component and its translations by every (dy, dx) ∈ [−δ, δ]² (δ =
///     `shift`, surface irregularities, Appendix) are pooled into B, except the translations
///     that would push mass out of the window.
///  6. **Normalise**: each training vector is scaled to unit l2 norm — the scale in which the
///     coder's ε is a relative residual and its l1 penalty is well posed (the atoms are
///     converted to unit mass only at the end of learning).
/// Optionally B is subsampled uniformly to `maxSize` vectors (seeded, without replacement),
/// choosing among (LTF, translation) pairs before any is materialised.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "vitrail/model/ltm.h"

namespace vitrail {

/// Neighbourhood used by the connected-component analysis.
enum class Connectivity { Four = 4, Eight = 8 };

struct TrainingSetOptions {
  double threshold = 0.02;       ///< foreground: weight ≥ threshold × the LTF's peak (in [0, 1))
  Connectivity connectivity = Connectivity::Eight;
  int shift = 1;                 ///< δ, the largest translation in cells (≥ 0)
  double emptyThreshold = 1e-3;  ///< skip LTFs whose peak ≤ this × the largest peak of all
  bool keepBorder = false;       ///< keep components touching the light plane's edge
  double supportPercentile = 0.99;  ///< quantile of the component extents reported as v
  std::int64_t maxSize = 0;      ///< subsample B to at most this many vectors (0 = keep all)
  std::uint64_t seed = 0;        ///< seed of the subsampling
  int threads = 0;               ///< 0 = all cores
};

/// The training container B of Algorithm 1, with what the pooling found.
struct TrainingSet {
  int window = 0;              ///< w (ν = w²)
  std::vector<float> samples;  ///< size() × ν, row-major, each of unit l2 norm
  int support = 0;             ///< estimated support v of the material, in cells
  int shift = 0;               ///< δ used
  double threshold = 0;        ///< threshold used
  Connectivity connectivity = Connectivity::Eight;
  std::int64_t ltfs = 0;           ///< LTFs examined
  std::int64_t kept = 0;           ///< LTFs whose component was pooled
  std::int64_t skippedEmpty = 0;   ///< LTFs skipped as empty / near zero
  std::int64_t skippedBorder = 0;  ///< LTFs skipped as cut by the light plane's edge
  std::int64_t pooled = 0;         ///< vectors before subsampling (components × their translations)

  int nu() const { return window * window; }
  std::int64_t size() const { return window > 0 ? std::int64_t(samples.size() / std::size_t(nu())) : 0; }
  const float* sample(std::int64_t i) const { return samples.data() + std::size_t(i) * nu(); }
};

/// Builds B from one or more LTMs (all with the same window; per-channel or coupled, any C).
/// \throw InvalidArgument on an empty list, mismatched windows or out-of-range options.
TrainingSet buildTrainingSet(const std::vector<const Ltm*>& ltms, const TrainingSetOptions& options = {});

/// Wraps vectors already pooled elsewhere (n × ν row-major, non-negative) as a training set,
/// normalising each to unit l2 norm. All-zero vectors are dropped; the support is the 99th
/// percentile of the extents of the vectors' non-zero cells.
/// \throw InvalidArgument on a bad size or a negative / non-finite weight.
TrainingSet trainingSetFromSamples(int window, const float* samples, std::int64_t count);

/// A uniform random subset of `maxSize` vectors of `set` (without replacement, order kept,
/// seeded; the same selection rule as the pooling's). The set itself if it is not larger.
TrainingSet subsampleTrainingSet(const TrainingSet& set, std::int64_t maxSize, std::uint64_t seed);

/// Bounding box and size of a connected component in a w × w window.
struct Component {
  int cells = 0;   ///< 0 when the LTF has no foreground
  double mass = 0;
  int rowMin = 0, rowMax = -1, colMin = 0, colMax = -1;
  int extent() const { return cells ? std::max(rowMax - rowMin, colMax - colMin) + 1 : 0; }
};

/// Algorithm 1, first loop: the largest connected component of the w × w LTF `ltf` (row-major)
/// among cells ≥ `threshold` × its peak. Writes the component's weights to `out` (w², other
/// cells 0) and returns its box. `out` may alias `ltf`.
Component largestComponent(const float* ltf, int window, double threshold, Connectivity connectivity, float* out);

/// Translates a w × w LTF by (dy, dx) cells: out(i, j) = in(i − dy, j − dx), zeros shifted in
/// (what would leave the window is lost: the pooling only asks for shifts that lose nothing).
void translateLtf(const float* in, int window, int dy, int dx, float* out);

}  // namespace vitrail
