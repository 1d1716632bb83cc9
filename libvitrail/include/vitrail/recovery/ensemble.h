// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Eqs. (10)–(12) bagged over frame subsets: the average of M recoveries, each solved from
/// its own random subset of the frames.
///
/// Why: with few controlled patterns (P well below the ν = w² cells of a window), one solve's
/// certified optimum is a sparse vertex of the dictionary's cone, and which of the many codes that
/// fit the data it lands on is decided by the noise. Each member of the ensemble sees a different
/// subset of the frames and lands elsewhere; their average (bagging) averages those choices out,
/// as an estimate of T: its codes are the union of the members' terms, each weight the mean of the
/// members' (an exact representation of the averaged T, with more terms a row than one member's).
///
/// When: with few patterns (P well below ν), where the SNR of T gained in every case measured (a
/// floodlight relit mostly gained too); from P ≈ ν/2 a floodlight relit loses about a decibel. Figures (they go stale here, so they live
/// there): docs/decisions.md, "Bagging eq. (10) over frame subsets", from `bench/bench_ensemble.py`.
/// It costs M recoveries of round(fraction · P) frames each. `recover_sparse`'s default
/// (`ensemble = "auto"`, `autoEnsembleMembers`) turns it on below P = ν/3 only.
#pragma once

#include <cstdint>
#include <vector>

#include "vitrail/recovery/sparse.h"

namespace vitrail {

/// Options of `recoverSparseEnsemble`.
struct EnsembleOptions {
  int members = 16;         ///< M recoveries averaged
  double fraction = 0.9;    ///< share of the frames each member keeps (rounded; at least one frame)
  std::uint64_t seed = 0;   ///< the subsets are drawn from this seed (the same seed, the same LTM)
  /// Calibrate each row's mass (its floodlight response) on the members' held-out frames: the mean's
  /// mass becomes w · its own + (1 − w) · eq. (7)'s, w ∈ [0, 1] the stacking weight of the two
  /// estimates fit on the frames each member left out, where the frames are independent enough
  /// for that (controlled patterns; see `recoverSparseEnsemble`).
  bool calibrateMass = true;
};

/// The members `ensemble = "auto"` averages for P frames and a dictionary window of ν = w_d² cells:
/// `EnsembleOptions{}.members` when 3P < ν (few patterns: the SNR of T gained in every case
/// measured), else 0 (one recovery; from P ≈ ν/2 a floodlight relit loses).
int autoEnsembleMembers(int frames, int windowCells);

/// The frame subsets `recoverSparseEnsemble` solves, ascending indices into the P frames: member m
/// keeps round(fraction · P) frames (at least 1) drawn without replacement from `seed`.
/// \throw InvalidArgument if members < 1, fraction is not in (0, 1] or P < 1.
std::vector<std::vector<int>> ensembleSubsets(int frames, const EnsembleOptions& options);

/// M = options.members recoveries by `recoverSparse(…, sparse)`, member m from the frames of
/// `ensembleSubsets(P, options)[m]`, averaged into one coded LTM (same geometry, coupling and
/// dictionary as one member's). Metadata: one member's, with `patterns` = P, the solves' counts
/// summed and their worst figures (KKT, conditioning) the worst over members, `ensemble_members`,
/// `ensemble_fraction`, `ensemble_seed` and `ensemble_subsets` (the members' frames, "0,2,…;1,…").
/// Progress and cancellation: `sparse.progress`, over all members.
///
/// With `calibrateMass`, member m is also solved by eq. (7) (`recoverBanded`) on its frames, and both
/// predict the frames it left out: w = argmin Σ_m Σ_{p∉S_m} ‖y_p − (w T_m + (1 − w) T7_m) ℓ_p‖²,
/// clipped to [0, 1] (non-finite and saturated observations left out; no held-out frame: w = 1).
/// Each (pixel, channel)'s code weights are then scaled so that its floodlight response is
/// w · the mean's + (1 − w) · that of eq. (7) on all frames: the codes and their supports stay, and
/// so does the file kind. Few patterns leave a pixel's mass — what a floodlight or any broad light
/// relights — least determined; eq. (7)'s estimate of it errs independently of the prior's.
/// Only where the frames are distinct enough to validate on — as many resolved directions as frames
/// (`resolvedDirections` at 1e-2, at least 3/4 of min(P, ν)): controlled patterns, not skies, whose
/// held-out frames repeat the kept ones and would reward eq. (7) for fitting the sky; and only with
/// few frames (3P < ν_d, `autoEnsembleMembers`'s regime), the only one where it was measured to help.
/// Metadata: `ensemble_mass_calibrated` (0/1), `ensemble_frame_directions` (below 3P < ν_d, where
/// it is judged) and, when calibrated,
/// `ensemble_mass_weight` (w), `ensemble_mass_heldout_frames`.
/// \throw InvalidArgument as recoverSparse and ensembleSubsets; Cancelled if the callback said stop.
Ltm recoverSparseEnsemble(ConstStackView Y, ConstStackView L, const BandGeometry& geometry, const Dictionary& dict,
                          const SparseRecoveryOptions& sparse, const EnsembleOptions& options = {});

}  // namespace vitrail
