// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Model tiers: model no more than a scene needs, chosen per tile.
///
/// The paper's Fig. 4 renders one window with three models of rising cost. The tiers here, all
/// stored as ordinary `Ltm`s (so the LTM file format holds them unchanged):
///  - `Transmittance` (Fig. 4a, "coloured transparent", ν = 1): each row is its mass t_{n,c}
///    on one light cell — the cell nearest the row's centroid. Banded with w = 1 when every such
///    cell is the anchor, else coded against a one-atom 1 × 1 delta dictionary, one term a row
///    shifted to that cell (refraction by surface irregularities).
///  - `Homogeneous` (Fig. 4b): one shared PSF k × per-pixel transmittance, row = t_{n,c} k.
///    The PSF is discretised at each sub-pixel phase of the camera-to-light map (the fractional
///    part of (u, v), `phaseBins` bins an axis: for a camera 2× finer than the light, 4 phases),
///    so the model is a coded LTM with a dictionary of those few PSF atoms, one term a row.
///    The PSF is estimated from a band by alternating least squares (rank one per phase: k from
///    t, then t from k, ≥ 0), over rows whose window lies on the light plane.
///  - `Banded`: the row truncated to the central w' × w' cells, rescaled to keep its mass;
///    w' = w is the reference itself.
///  - `Coded` (Fig. 4c): sparse codes in a material dictionary — the reference's own codes when
///    it is coded, else the band encoded with `encode` (learning/learn.h).
///
/// `chooseTiers` relights the reference and every candidate under held-out illuminations and,
/// per tile of camera pixels, keeps the cheapest candidate (bytes of its rows in the joined
/// model of `assembleTiers`: code terms and row index, a banded row's non-zero cells counted as
/// terms — so a 3 × 3 band does not look cheaper than the 4 codes that replace it) whose
/// relit SNR against the reference, \f$ 10 \log_{10} (\sum y^2 / \sum (\hat y - y)^2) \f$ over the
/// tile, its channels and the held-out frames, is at least `minSnrDb`.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "vitrail/learning/dictionary.h"
#include "vitrail/learning/learn.h"
#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"
#include "vitrail/model/parallel.h"

namespace vitrail {

/// Model tiers, cheapest first.
enum class Tier { Transmittance = 0, Homogeneous = 1, Banded = 2, Coded = 3 };
/// "transmittance", "homogeneous", "banded", "coded".
const char* tierName(Tier tier);
/// The tier named `name`. \throw InvalidArgument naming the tiers.
Tier tierFromName(const std::string& name);

/// The transmittance tier of `reference` (file comment).
Ltm fitTransmittance(const Ltm& reference, int threads = 0);

/// Options of `fitHomogeneous`.
struct HomogeneousOptions {
  int phaseBins = 4;   ///< sub-pixel phase bins per axis (1 = one PSF for every pixel)
  int iterations = 4;  ///< alternating least-squares rounds
  int threads = 0;
};
/// The homogeneous tier of a per-channel `reference`: shared PSF(s) × per-pixel transmittance.
/// \throw InvalidArgument for colour-coupled LTMs or bad options.
Ltm fitHomogeneous(const Ltm& reference, const HomogeneousOptions& options = {});

/// The homogeneous tier recovered straight from data — observations `Y` `(P, H_c, W_c, C)` under
/// illuminations `L` `(P, H_l, W_l, C or 1)` — by alternating non-negative least squares: t per
/// row in closed form (t = max(0, ⟨y, z⟩ / ⟨z, z⟩), z = k L_n), then each phase's PSF by exact NNLS
/// on $ \sum_n t_n^2 L_n L_n^	op $ (solvers/nnls.h), normalised to unit mass. Unknowns are ν a
/// phase plus one a row, so far fewer patterns than ν suffice (eq. 7 needs P > ν). Per-channel.
/// The metadata records `objective` (the final ½ Σ residual²) and `iterations`.
/// 	hrow InvalidArgument naming the mismatched size, or a non-finite value.
Ltm fitHomogeneousFromData(ConstStackView Y, ConstStackView L, const BandGeometry& geometry,
                           const HomogeneousOptions& options = {});

/// The banded tier at window `window` (odd, ≤ the reference's): central cells, mass kept.
Ltm fitBanded(const Ltm& reference, int window, int threads = 0);

/// The coded tier of a banded per-channel `reference` in `dict` (same window): each row coded by
/// `encode` with `coding` options, codes below 1e-6 of the row's largest dropped.
Ltm fitCoded(const Ltm& reference, const Dictionary& dict, const CodingOptions& coding = {});

/// Options of `chooseTiers`.
struct TierOptions {
  double minSnrDb = 30;         ///< tolerance: relit SNR of a tile against the reference, dB
  int tileSize = 32;            ///< camera pixels per tile side
  std::vector<int> bandWindows; ///< banded windows to try; empty = 3, 5, ..., w (w = the reference)
  HomogeneousOptions homogeneous;
  CodingOptions coding;         ///< for `fitCoded` when the reference is banded and a dictionary is given
  int threads = 0;
  Progress progress;
};

/// One candidate model of the whole LTM.
struct TierCandidate {
  Tier tier = Tier::Banded;
  int window = 0;             ///< banded tiers: w'; others: the model's window
  std::size_t bytes = 0;      ///< the whole model (Ltm::bandBytes)
  double snrDb = 0;           ///< relit SNR over the whole LTM
  std::string label() const;  ///< e.g. "banded w=5"
};

/// The choice for one tile.
struct TileTier {
  int x0 = 0, y0 = 0, width = 0, height = 0;  ///< camera pixels
  int chosen = -1;                            ///< index into TierReport::candidates
  std::vector<double> snrDb;                  ///< per candidate
  std::vector<std::size_t> bytes;             ///< per candidate: bytes of its rows in the tile
};

/// Outcome of `chooseTiers`.
struct TierReport {
  std::vector<TierCandidate> candidates;  ///< in increasing tier order
  std::vector<TileTier> tiles;            ///< row-major, tilesX × tilesY
  int tilesX = 0, tilesY = 0, tileSize = 0;
  double minSnrDb = 0;
  std::size_t referenceBytes = 0;  ///< the reference's rows, as it holds them (band or codes)
  std::size_t chosenBytes = 0;     ///< sum over tiles of the chosen candidate's rows, as joined
  /// Tier of the tile holding camera pixel (x, y).
  Tier tierAt(int x, int y) const;
  /// Number of tiles per tier (indexed by Tier).
  std::array<int, 4> counts() const;
  /// A few lines: candidates (bytes, SNR), tiles per tier, bytes chosen vs reference.
  std::string describe() const;
};

/// Chooses a tier per tile (file comment). `heldOut` are illuminations `(P, H_l, W_l, C_l)`
/// not used to recover `reference`; `dict` (optional, may be null) enables the coded tier of a
/// banded reference. A coded reference is its own coded candidate.
/// \throw InvalidArgument naming the mismatch; Cancelled if the progress callback said stop.
TierReport chooseTiers(const Ltm& reference, ConstStackView heldOut, const TierOptions& options = {},
                       const Dictionary* dict = nullptr);

/// The candidate model `index` of a report, rebuilt from `reference` with the same options.
Ltm buildCandidate(const Ltm& reference, const TierCandidate& candidate, const TierOptions& options = {},
                   const Dictionary* dict = nullptr);

/// One LTM holding, in each tile of `report`, the rows of the tile's chosen candidate: what a
/// window modelled "no more than it needs" is stored and relit as. It is a coded LTM of the
/// reference's geometry whose atoms are w × w (w = the reference's window): each coded
/// candidate's atoms placed at the shifts its rows use them at (the homogeneous tier's PSFs
/// among them), and unit cells for the transmittance and banded tiles (one term per non-zero
/// weight). Each tile relights exactly as its chosen model does (to float rounding), and the LTM
/// file stores the result unchanged. `options` and `dict` must be those `report` was made with
/// (the candidates are rebuilt). Metadata: `model` = "tiers", `tier_tile_size`, `tier_map` (one
/// letter a tile, row-major: t(ransmittance), h(omogeneous), b(anded), c(oded)), `tier_tiles_*`.
/// \throw InvalidArgument if the report's tiles do not cover the reference, or name no
///        candidate; OutOfRange if more than 65535 atoms would be needed.
Ltm assembleTiers(const Ltm& reference, const TierReport& report, const TierOptions& options = {},
                  const Dictionary* dict = nullptr);

}  // namespace vitrail
