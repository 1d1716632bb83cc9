// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Procedural stained glass: ground-truth banded LTMs with the heterogeneity the paper
///        describes (Sec. III), for validating recoveries the way Sec. VII-A does.
///
/// Model. Camera pixel n = (x, y) sees the light plane through a point scattering function
/// (PSF) centred at its light position \f$ (u, v) \f$ (`BandGeometry::lightPosition`) plus a
/// surface shift \f$ s_n \f$ (refraction at surface irregularities, Sec. III-B d, Fig. 3d):
/// \f$ c_n = (u, v) + s_n \f$, \f$ |s_n| < \delta \f$. Its row of T over window cell (i, j), whose
/// light-plane centre is \f$ (a_x - h + j + ½,\ a_y - h + i + ½) \f$ (geometry.h), is
/// \f[ \tau_n[c](i, j) = t_{n,c}\; k_n(i, j), \qquad \sum_{i,j} k_n(i, j) = 1, \f]
/// i.e. a unit-mass kernel times the per-channel transmittance \f$ t_{n,c} \f$ (so
/// \f$ \sum_m T[n, m] = t_{n,c} \f$, the pixel's total transmittance). The kernel is an
/// anisotropic Gaussian integrated over each cell (4 × 4 sub-samples per cell), plus, in air
/// bubbles, a displaced secondary lobe (the bubble acts as a small lens, Fig. 2a, Fig. 14):
/// \f$ k_n \propto G(\cdot; c_n, \Sigma_n) / Z_1 + w\, G(\cdot; c_n + d_n, \Sigma'_n) / Z_2 \f$. It
/// has compact support: only cells whose centre lies within the support radius R of \f$ c_n \f$,
/// inside the window and on the light plane, carry weight; the kernel is normalised over those
/// cells, so the mass stays \f$ t_{n,c} \f$ near the plane's border too. Structural zeros
/// (cells outside the light plane) are exactly 0. σ = 0 is the delta PSF of transparent glass
/// (Fig. 3a/b): all weight in the one cell containing \f$ c_n \f$.
///
/// Heterogeneity (Sec. III): σ varies log-normally and smoothly over the slab, with a smoothly
/// varying elongation and orientation; corroded patches widen the PSF and darken it (Fig. 2c);
/// bubbles displace part of the light (Fig. 2a); grisaille paint darkens and scatters; lead came
/// is opaque (T = 0). Panes take colours from a palette.
///
/// Randomness. All of it comes from `GlassLayout::seed` through counter-based draws (SplitMix64,
/// `CounterRng` in noise.h): identical on every platform and for any thread count. A
/// `GlassMaterial` is a *distribution* of PSFs, not a realisation: two slabs simulated with the
/// same material and different layout seeds are two pieces of "the same material" (Sec. VII-A:
/// the dictionary learnt on one slab recovers the other). Smooth fields are random Fourier
/// features (Rahimi & Recht 2007) with a Gaussian spectrum: stationary, marginally ≈ N(0, 1),
/// with correlation length `featureScale`; they are evaluated at each pixel's light position, so
/// a crop of a slab does not change the fields, only the coverage thresholds are fixed from the
/// normal quantiles.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "vitrail/model/geometry.h"
#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"

namespace vitrail {

/// Classes of `SimulatedGlass::labels` (one per camera pixel; the first that applies, in the
/// order lead, bubble, paint, corrosion, glass — their effects combine).
enum GlassLabel : int {
  LabelGlass = 0,      ///< plain (possibly shifted, heterogeneous) translucent glass
  LabelLead = 1,       ///< lead came: opaque, every weight 0
  LabelPaint = 2,      ///< grisaille paint: lower transmittance, extra scatter
  LabelBubble = 3,     ///< air bubble: displaced secondary PSF lobe
  LabelCorrosion = 4,  ///< corroded surface: wider PSF, lower transmittance
};

/// \brief The PSF family of one glass type (a distribution; the layout seed realises it).
///
/// Lengths are in light pixels. Defaults are `heterogeneous()`.
struct GlassMaterial {
  /// Mean PSF standard deviation σ (geometric mean of the two axes); 0 = delta PSF (clear glass).
  double sigma = 0.8;
  /// Spatial spread of σ: std of log σ (σ = sigma · exp(spread · f − spread²/2), f a smooth N(0,1) field).
  double sigmaSpread = 0.2;
  /// Anisotropy a ∈ [0, 1): the axis ratio σ_major/σ_minor varies smoothly in [1, 1 + a].
  double anisotropy = 0.3;
  /// Support radius R: cells whose centre is farther than R from the PSF centre are exactly 0.
  /// At least 1. With window w, R + shiftAmplitude ≤ (w − 1)/2 + ½ keeps the disc inside the window;
  /// otherwise the window clips it.
  double supportRadius = 3.0;
  /// Correlation length of the smooth random fields (σ, anisotropy, corrosion, shift, thickness).
  double featureScale = 6.0;
  /// Relative smooth variation of the transmittance (glass thickness), std, in [0, 1).
  double transmittanceVariation = 0.05;
  /// Expected number of air bubbles per 1000 light pixels of area.
  double bubbleDensity = 3.0;
  /// Mean bubble radius (radii vary uniformly in [0.6, 1.4] × this), in (0, 10].
  double bubbleRadius = 1.5;
  /// Distance of the bubble's secondary lobe from the PSF centre (varies in [0.8, 1.2] × this;
  /// 1–2 light px is typical). The lobe points away from the bubble centre.
  double bubbleDisplacement = 1.5;
  /// Mass of the secondary lobe relative to the primary one (> 1 moves the PSF peak).
  double bubbleLobeWeight = 1.5;
  /// Fraction of the slab that is corroded, in [0, 1].
  double corrosionCoverage = 0.12;
  /// Corrosion strength s ∈ [0, 1]: at full corrosion σ × (1 + s) and transmittance × (1 − s/2).
  double corrosionStrength = 0.5;
  /// Surface-shift amplitude δ: a smooth random field with |shift| < δ.
  double shiftAmplitude = 0.75;

  /// Realistic heterogeneous glass: varying σ ≈ 0.8, bubbles, corrosion, shifts (Fig. 3d, 4c).
  static GlassMaterial heterogeneous() { return {}; }
  /// Homogeneous translucent glass: one PSF everywhere, no bubbles, corrosion or shifts — with a
  /// single-colour, unpainted layout the LTM is Toeplitz (Fig. 3c, 4b).
  static GlassMaterial homogeneous();
  /// Transparent coloured glass: delta PSF (ν = 1 effectively, Fig. 3a, 4a).
  static GlassMaterial clear();

  /// One-line description of the fields.
  std::string describe() const;
};

/// \brief The window's design: panes, lead came, grisaille and colours. Sizes in camera pixels.
struct GlassLayout {
  /// Typical pane diameter (panes are the cells of a jittered Voronoi tessellation); 0 = one pane.
  double paneSize = 32;
  /// Width of the opaque lead came between panes (0 = none).
  double leadWidth = 2;
  /// Fraction of the glass covered by grisaille paint strokes, in [0, 1].
  double paintFraction = 0.08;
  /// Transmittance factor under paint, in [0, 1].
  double paintTransmittance = 0.3;
  /// Extra PSF σ under paint, light px, added in quadrature.
  double paintScatter = 0.5;
  /// Pane colours: RGB transmittances in (0, 1]; each pane draws one. One-channel slabs use
  /// the mean of the three.
  std::vector<std::array<double, 3>> palette = defaultPalette();
  /// Seeds every random choice of the slab (layout and the material's realisation).
  std::uint64_t seed = 0;

  /// Ruby, cobalt blue, green, amber, murrey (purple) and a greenish white.
  static std::vector<std::array<double, 3>> defaultPalette();
  std::string describe() const;
};

/// \brief A simulated slab: its ground-truth LTM and the per-pixel truth behind it.
struct SimulatedGlass {
  Ltm ltm;              ///< per-channel banded LTM (C = 1 or 3)
  Image labels;         ///< (H_c, W_c, 1): a `GlassLabel` per pixel
  Image shifts;         ///< (H_c, W_c, 2): surface shift (s_u, s_v) in light px
  Image transmittance;  ///< (H_c, W_c, C): the mass of each row, Σ_m T[n, m] per channel
};

/// \brief Simulates a slab of `material` laid out as `layout`, on `geometry`, with `channels`
///        = 1 or 3 output channels. Deterministic in `layout.seed`; `threads` = 0 uses every core.
///
/// The LTM's metadata records `method` = "simulated-glass", the seed and the two descriptions.
/// \throw InvalidArgument naming the bad field (expected range and value given).
SimulatedGlass simulateGlass(const BandGeometry& geometry, int channels, const GlassMaterial& material,
                             const GlassLayout& layout, int threads = 0);

}  // namespace vitrail
