// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Support compactness of a recovered LTM: how much of each light transport function's
/// energy lies off a compact lobe (Fig. 17: the baselines fail by spreading it out).
///
/// For every camera pixel n and output channel c, the row \f$ \tau_{n,c} \f$ (all input slots of
/// a colour-coupled LTM together) is split into a *support* and the rest, and the measure is
/// the share of its energy \f$ \sum \tau^2 \f$ outside the support, in [0, 1] (0 = compact):
///  - without a reference: the support is the largest 8-connected component (4 on request)
///    of the cells at or above `threshold` × the row's peak, per slot — Algorithm 1's
///    segmentation (`largestComponent`). Sub-threshold cells count as outside; with the
///    default 2% they weigh at most 0.04% of the peak's energy each.
///  - against the truth (simulation): the support is every cell where the true row is at or
///    above `threshold` × its own peak. The windows may differ (the smaller is centred in the
///    larger, as `snr` does); estimate cells outside the truth's window are outside. A
///    colour-coupled estimate (eq. 12) may be measured against a per-channel truth, which
///    it holds as its diagonal slots: the cross-channel slots have no support.
/// Coded LTMs are decoded first. Rows with no energy are *empty*: their share is 0 and they are
/// left out of the mean (counted in `emptyRows`), so an all-zero estimate is not called compact
/// by the mean alone — check `emptyRows`. Against the truth, rows whose true row is all zero
/// (leads, opaque paint) have no support: any energy there is outside (share 1 in `perPixel`,
/// counted in `energyWeighted`), but they are left out of `mean` and counted in `emptyRows` —
/// a mean of shares would otherwise let a speck of noise on an opaque pixel weigh as much as
/// a whole scattered lobe.
#pragma once

#include <cstdint>

#include "vitrail/learning/training_set.h"
#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"

namespace vitrail {

struct CompactnessOptions {
  double threshold = 0.02;                         ///< support: cells ≥ threshold × the row's peak, in [0, 1)
  Connectivity connectivity = Connectivity::Eight;  ///< of the largest component (no reference only)
  int threads = 0;
};

/// The measure, per pixel and averaged.
struct Compactness {
  double mean = 0;            ///< mean share over the non-empty rows (0 if every row is empty)
  double energyWeighted = 0;  ///< total energy outside / total energy (rows weighted by their energy)
  Image perPixel;             ///< (H_c, W_c, C): each row's share outside (0 for empty rows)
  std::int64_t rows = 0;      ///< pixel-channel rows measured
  std::int64_t emptyRows = 0; ///< rows left out of the mean: no energy (or, against the truth, no true support)
};

/// Share of each row's energy outside its largest connected component.
/// \throw InvalidArgument on an empty LTM or a threshold outside [0, 1).
Compactness compactness(const Ltm& ltm, const CompactnessOptions& options = {});

/// Share of each row's energy outside the true support (cells ≥ threshold × the true row's peak).
/// \throw InvalidArgument if the LTMs differ in camera / light sizes, mapping or channels, or the
///        truth is coupled and the estimate is not.
Compactness compactness(const Ltm& ltm, const Ltm& truth, const CompactnessOptions& options = {});

}  // namespace vitrail
