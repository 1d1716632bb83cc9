// SPDX-License-Identifier: Apache-2.0
#include "vitrail/simulate/glass.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "vitrail/model/parallel.h"
#include "vitrail/simulate/noise.h"

namespace vitrail {

GlassMaterial GlassMaterial::homogeneous() {
  GlassMaterial m;
  m.sigmaSpread = 0;
  m.anisotropy = 0;
  m.transmittanceVariation = 0;
  m.bubbleDensity = 0;
  m.corrosionCoverage = 0;
  m.corrosionStrength = 0;
  m.shiftAmplitude = 0;
  return m;
}

GlassMaterial GlassMaterial::clear() {
  GlassMaterial m = homogeneous();
  m.sigma = 0;
  m.supportRadius = 1;
  return m;
}

std::string GlassMaterial::describe() const {
  std::ostringstream os;
  os << "GlassMaterial(sigma=" << sigma << ", sigma_spread=" << sigmaSpread << ", anisotropy=" << anisotropy
     << ", support_radius=" << supportRadius << ", feature_scale=" << featureScale
     << ", transmittance_variation=" << transmittanceVariation << ", bubble_density=" << bubbleDensity
     << ", bubble_radius=" << bubbleRadius << ", bubble_displacement=" << bubbleDisplacement
     << ", bubble_lobe_weight=" << bubbleLobeWeight << ", corrosion_coverage=" << corrosionCoverage
     << ", corrosion_strength=" << corrosionStrength << ", shift_amplitude=" << shiftAmplitude << ")";
  return os.str();
}

std::vector<std::array<double, 3>> GlassLayout::defaultPalette() {
  return {{0.80, 0.10, 0.08},   // ruby (copper red)
          {0.12, 0.22, 0.75},   // cobalt blue
          {0.18, 0.62, 0.25},   // green
          {0.85, 0.68, 0.18},   // amber / silver-stain yellow
          {0.50, 0.18, 0.55},   // murrey (purple)
          {0.80, 0.82, 0.74}};  // greenish white
}

std::string GlassLayout::describe() const {
  std::ostringstream os;
  os << "GlassLayout(pane_size=" << paneSize << ", lead_width=" << leadWidth << ", paint_fraction=" << paintFraction
     << ", paint_transmittance=" << paintTransmittance << ", paint_scatter=" << paintScatter
     << ", palette=" << palette.size() << " colours, seed=" << seed << ")";
  return os.str();
}

namespace {

constexpr double kPi = 3.141592653589793;
constexpr int kSub = 4;             // sub-samples per cell axis when integrating a Gaussian
constexpr int kTerms = 32;          // random Fourier features per smooth field
constexpr double kBubbleCell = 16;  // bubble grid cell, light px (bubble radii stay below it)
constexpr double kMinSigma = 0.05;  // below this a Gaussian is a delta at the cell scale

double normalCdf(double x) { return 0.5 * std::erfc(-x / std::sqrt(2.0)); }

// Φ⁻¹(p) by bisection (called a few times per slab: simplicity over speed).
double normalQuantile(double p) {
  if (p <= 0) return -std::numeric_limits<double>::infinity();
  if (p >= 1) return std::numeric_limits<double>::infinity();
  double lo = -40, hi = 40;
  for (int i = 0; i < 200 && hi - lo > 1e-13; ++i) {
    const double mid = 0.5 * (lo + hi);
    (normalCdf(mid) < p ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

// A stationary smooth random field, marginally ≈ N(0, 1): random Fourier features with a
// Gaussian spectrum of correlation length `scale` (Rahimi & Recht 2007).
class SmoothField {
 public:
  SmoothField(std::uint64_t seed, int id, double scale) {
    CounterRng rng(seed, std::uint64_t(RandomStream::GlassField), std::uint64_t(id));
    for (int k = 0; k < kTerms; ++k) {
      wx_[k] = rng.normal() / scale;
      wy_[k] = rng.normal() / scale;
      phase_[k] = 2 * kPi * rng.uniform();
    }
  }
  // Adds the field at (u0 + i du, v0 + i dv), i in [0, n), to out[i]; angle-addition recurrence
  // along the row (rounding drift ~1e-16 per step).
  void row(double u0, double v0, double du, double dv, int n, double* out) const {
    const double amp = std::sqrt(2.0 / kTerms);
    for (int i = 0; i < n; ++i) out[i] = 0;
    for (int k = 0; k < kTerms; ++k) {
      const double t0 = wx_[k] * u0 + wy_[k] * v0 + phase_[k], dt = wx_[k] * du + wy_[k] * dv;
      double c = std::cos(t0), s = std::sin(t0);
      const double cd = std::cos(dt), sd = std::sin(dt);
      for (int i = 0; i < n; ++i) {
        out[i] += amp * c;
        const double cn = c * cd - s * sd;
        s = s * cd + c * sd;
        c = cn;
      }
    }
  }

 private:
  double wx_[kTerms], wy_[kTerms], phase_[kTerms];
};

enum FieldId { FSigma, FAniso, FOrient, FCorrosion, FShiftU, FShiftV, FThickness, FPaint, FieldCount };

struct Bubble {
  double cx, cy, r, dx, dy, d;  // centre, radius, preferred lobe direction (unit), lobe distance
};

// Jittered-grid Voronoi panes (camera px) and the bubble grid (light px), generated once.
struct Layout {
  // Panes.
  bool panes = false;
  double size = 0;
  int gx0 = 0, gy0 = 0, gw = 0, gh = 0;
  std::vector<double> sx, sy;
  std::vector<int> colour;
  // Bubbles.
  int bx0 = 0, by0 = 0, bw = 0, bh = 0;
  std::vector<std::vector<Bubble>> bubbles;
};

Layout makeLayout(const BandGeometry& g, const GlassMaterial& mat, const GlassLayout& lay) {
  Layout L;
  const Size2 cam = g.camera();
  if (lay.paneSize > 0) {
    L.panes = true;
    L.size = lay.paneSize;
    L.gx0 = -2;
    L.gy0 = -2;
    L.gw = int(std::ceil(cam.width / lay.paneSize)) + 5;
    L.gh = int(std::ceil(cam.height / lay.paneSize)) + 5;
    L.sx.resize(std::size_t(L.gw) * L.gh);
    L.sy.resize(L.sx.size());
    L.colour.resize(L.sx.size());
    for (int j = 0; j < L.gh; ++j)
      for (int i = 0; i < L.gw; ++i) {
        const std::size_t k = std::size_t(j) * L.gw + i;
        CounterRng rng(lay.seed, std::uint64_t(RandomStream::GlassPane),
                       (std::uint64_t(std::uint32_t(i + L.gx0)) << 32) | std::uint32_t(j + L.gy0));
        L.sx[k] = (i + L.gx0 + 0.5 + 0.8 * (rng.uniform() - 0.5)) * lay.paneSize;
        L.sy[k] = (j + L.gy0 + 0.5 + 0.8 * (rng.uniform() - 0.5)) * lay.paneSize;
        L.colour[k] = int(rng.below(lay.palette.size()));
      }
  }
  if (mat.bubbleDensity > 0) {
    // Bounding box of the pixels' light positions (the map is affine: its corners suffice).
    double umin = 1e300, umax = -1e300, vmin = 1e300, vmax = -1e300;
    for (int y : {0, cam.height - 1})
      for (int x : {0, cam.width - 1}) {
        const auto p = g.lightPosition(x, y);
        umin = std::min(umin, p[0]);
        umax = std::max(umax, p[0]);
        vmin = std::min(vmin, p[1]);
        vmax = std::max(vmax, p[1]);
      }
    L.bx0 = int(std::floor(umin / kBubbleCell)) - 1;
    L.by0 = int(std::floor(vmin / kBubbleCell)) - 1;
    L.bw = int(std::floor(umax / kBubbleCell)) + 2 - L.bx0;
    L.bh = int(std::floor(vmax / kBubbleCell)) + 2 - L.by0;
    L.bubbles.resize(std::size_t(L.bw) * L.bh);
    const double lambda = mat.bubbleDensity * kBubbleCell * kBubbleCell / 1000.0;
    for (int j = 0; j < L.bh; ++j)
      for (int i = 0; i < L.bw; ++i) {
        const int ci = i + L.bx0, cj = j + L.by0;
        CounterRng rng(lay.seed, std::uint64_t(RandomStream::GlassBubble),
                       (std::uint64_t(std::uint32_t(ci)) << 32) | std::uint32_t(cj));
        const std::int64_t n = rng.poisson(lambda);
        auto& list = L.bubbles[std::size_t(j) * L.bw + i];
        for (std::int64_t b = 0; b < n; ++b) {
          Bubble bb;
          bb.cx = (ci + rng.uniform()) * kBubbleCell;
          bb.cy = (cj + rng.uniform()) * kBubbleCell;
          bb.r = mat.bubbleRadius * (0.6 + 0.8 * rng.uniform());
          const double a = 2 * kPi * rng.uniform();
          bb.dx = std::cos(a);
          bb.dy = std::sin(a);
          bb.d = mat.bubbleDisplacement * (0.8 + 0.4 * rng.uniform());
          list.push_back(bb);
        }
      }
  }
  return L;
}

// Pane of camera point (px, py) and whether it lies on the lead came.
void paneAt(const Layout& L, double px, double py, double leadHalf, int& colour, bool& lead) {
  if (!L.panes) {
    colour = 0;
    lead = false;
    return;
  }
  const int gi = int(std::floor(px / L.size)) - L.gx0, gj = int(std::floor(py / L.size)) - L.gy0;
  double best = 1e300;
  std::size_t bestK = 0;
  // Sites are jittered by at most 0.4 cell: the nearest lies in the 3x3 block, the Voronoi edges
  // that matter come from the 5x5 block.
  for (int j = std::max(0, gj - 2); j <= std::min(L.gh - 1, gj + 2); ++j)
    for (int i = std::max(0, gi - 2); i <= std::min(L.gw - 1, gi + 2); ++i) {
      const std::size_t k = std::size_t(j) * L.gw + i;
      const double d2 = (px - L.sx[k]) * (px - L.sx[k]) + (py - L.sy[k]) * (py - L.sy[k]);
      if (d2 < best) {
        best = d2;
        bestK = k;
      }
    }
  colour = L.colour[bestK];
  lead = false;
  if (leadHalf <= 0) return;
  // Distance to the nearest Voronoi edge: min over other sites b of the distance to the bisector.
  for (int j = std::max(0, gj - 2); j <= std::min(L.gh - 1, gj + 2) && !lead; ++j)
    for (int i = std::max(0, gi - 2); i <= std::min(L.gw - 1, gi + 2); ++i) {
      const std::size_t k = std::size_t(j) * L.gw + i;
      if (k == bestK) continue;
      const double d2 = (px - L.sx[k]) * (px - L.sx[k]) + (py - L.sy[k]) * (py - L.sy[k]);
      // (d2 - best) / (2 |b - a|) < leadHalf, without the square root.
      const double sep2 = (L.sx[k] - L.sx[bestK]) * (L.sx[k] - L.sx[bestK]) +
                          (L.sy[k] - L.sy[bestK]) * (L.sy[k] - L.sy[bestK]);
      const double gap = d2 - best;
      if (gap * gap < 4 * leadHalf * leadHalf * sep2) {
        lead = true;
        break;
      }
    }
}

const Bubble* bubbleAt(const Layout& L, double u, double v) {
  if (L.bubbles.empty()) return nullptr;
  const int ci = int(std::floor(u / kBubbleCell)) - L.bx0, cj = int(std::floor(v / kBubbleCell)) - L.by0;
  const Bubble* found = nullptr;
  double bestRel = 1;
  for (int j = std::max(0, cj - 1); j <= std::min(L.bh - 1, cj + 1); ++j)
    for (int i = std::max(0, ci - 1); i <= std::min(L.bw - 1, ci + 1); ++i)
      for (const Bubble& b : L.bubbles[std::size_t(j) * L.bw + i]) {
        const double rel = ((u - b.cx) * (u - b.cx) + (v - b.cy) * (v - b.cy)) / (b.r * b.r);
        if (rel < bestRel) {
          bestRel = rel;
          found = &b;
        }
      }
  return found;
}

// Builds unit-mass kernels over the allowed cells of one pixel's window.
class KernelBuilder {
 public:
  explicit KernelBuilder(int w)
      : w_(w), h_(w / 2), allowed_(std::size_t(w) * w), rowAllowed_(std::size_t(w)), tmp_(std::size_t(w) * w),
        xs_(std::size_t(w) * kSub), ys_(xs_.size()), ex_(xs_.size()), ey_(xs_.size()) {}

  // Allowed cells: on the light plane, inside the window, centre within R of (fx, fy), the
  // PSF centre relative to the anchor cell's corner. Returns how many.
  int setSupport(const BandGeometry& g, Anchor a, double fx, double fy, double R) {
    int n = 0;
    for (int i = 0; i < w_; ++i) {
      rowAllowed_[std::size_t(i)] = 0;
      for (int j = 0; j < w_; ++j) {
        const double dx = (j - h_ + 0.5) - fx, dy = (i - h_ + 0.5) - fy;
        const bool ok = g.cellInside(a, i, j) && dx * dx + dy * dy <= R * R;
        allowed_[std::size_t(i) * w_ + j] = ok;
        rowAllowed_[std::size_t(i)] |= ok;
        n += ok;
      }
    }
    return n;
  }

  // Adds `weight` × (unit-mass kernel centred at (cx, cy), relative to the anchor corner) to `k`.
  // Gaussian with precision (A, B, C) integrated by sub-sampling, or a delta if `delta`.
  void add(double cx, double cy, bool delta, double A, double B, double C, double weight, double* k) {
    std::fill(tmp_.begin(), tmp_.end(), 0.0);
    double total = 0;
    if (!delta) {
      // exp(-q/2) with q = A dx² + 2B dx dy + C dy² factors as ex(dx) · ey(dy) · exp(-B dx dy), and
      // along a row of sub-samples the cross term is geometric: 2 exps per sample row instead of
      // one per sample.
      const int n = w_ * kSub;
      for (int k = 0; k < n; ++k) {
        xs_[k] = (k + 0.5) / kSub - h_ - cx;
        ys_[k] = (k + 0.5) / kSub - h_ - cy;
        ex_[k] = std::exp(-0.5 * A * xs_[k] * xs_[k]);
        ey_[k] = std::exp(-0.5 * C * ys_[k] * ys_[k]);
      }
      double xm = 0, ym = 0;
      for (int k = 0; k < n; ++k) {
        xm = std::max(xm, std::fabs(xs_[k]));
        ym = std::max(ym, std::fabs(ys_[k]));
      }
      const bool factored = std::fabs(B) * xm * ym < 300;  // else exp(-B dx dy) could overflow
      for (int i = 0; i < w_ && !factored; ++i)
        for (int j = 0; j < w_; ++j) {
          if (!allowed_[std::size_t(i) * w_ + j]) continue;
          double s = 0;
          for (int si = 0; si < kSub; ++si) {
            const double dy = ys_[std::size_t(i * kSub + si)];
            for (int sj = 0; sj < kSub; ++sj) {
              const double dx = xs_[std::size_t(j * kSub + sj)];
              s += std::exp(-0.5 * (A * dx * dx + 2 * B * dx * dy + C * dy * dy));
            }
          }
          tmp_[std::size_t(i) * w_ + j] = s;
          total += s;
        }
      for (int i = 0; i < w_ && factored; ++i) {
        if (!rowAllowed_[std::size_t(i)]) continue;
        const char* ok = allowed_.data() + std::size_t(i) * w_;
        double* dst = tmp_.data() + std::size_t(i) * w_;
        for (int si = 0; si < kSub; ++si) {
          const int ky = i * kSub + si;
          double cross = std::exp(-B * ys_[ky] * xs_[0]);
          const double ratio = std::exp(-B * ys_[ky] / kSub);
          const double eyv = ey_[ky];
          for (int j = 0; j < w_; ++j) {
            double s = 0;
            for (int sj = 0; sj < kSub; ++sj) {
              s += ex_[j * kSub + sj] * cross;
              cross *= ratio;
            }
            if (ok[j]) dst[j] += eyv * s;
          }
        }
        for (int j = 0; j < w_; ++j) total += dst[j];
      }
    }
    if (!(total > 0)) {
      // Delta (or a Gaussian too narrow to register): the allowed cell containing the centre,
      // else the allowed cell whose centre is nearest.
      int best = -1;
      double bestD = 1e300;
      for (int i = 0; i < w_; ++i)
        for (int j = 0; j < w_; ++j) {
          if (!allowed_[std::size_t(i) * w_ + j]) continue;
          const double x0 = j - h_, y0 = i - h_;
          const bool contains = cx >= x0 && cx < x0 + 1 && cy >= y0 && cy < y0 + 1;
          const double dx = x0 + 0.5 - cx, dy = y0 + 0.5 - cy;
          const double d = contains ? -1.0 : dx * dx + dy * dy;
          if (d < bestD) {
            bestD = d;
            best = i * w_ + j;
          }
        }
      if (best < 0) return;
      tmp_[std::size_t(best)] = 1;
      total = 1;
    }
    const double scale = weight / total;
    for (std::size_t c = 0; c < tmp_.size(); ++c) k[c] += scale * tmp_[c];
  }

 private:
  int w_, h_;
  std::vector<char> allowed_, rowAllowed_;
  std::vector<double> tmp_, xs_, ys_, ex_, ey_;
};

// Precision matrix (A, B, C) of a Gaussian with axis std s1 along angle theta and s2 across it.
void precision(double s1, double s2, double theta, double& A, double& B, double& C) {
  const double c = std::cos(theta), s = std::sin(theta);
  const double p1 = 1 / (s1 * s1), p2 = 1 / (s2 * s2);
  A = c * c * p1 + s * s * p2;
  B = c * s * (p1 - p2);
  C = s * s * p1 + c * c * p2;
}

void checkInputs(int channels, const GlassMaterial& m, const GlassLayout& l) {
  auto finite = [](double v) { return std::isfinite(v); };
  require(channels == 1 || channels == 3, "simulate_glass: channels must be 1 or 3, got ", channels);
  require(finite(m.sigma) && m.sigma >= 0, "simulate_glass: material.sigma must be >= 0 (0 = delta PSF), got ",
          m.sigma);
  require(finite(m.sigmaSpread) && m.sigmaSpread >= 0 && m.sigmaSpread <= 2,
          "simulate_glass: material.sigma_spread must be in [0, 2], got ", m.sigmaSpread);
  require(finite(m.anisotropy) && m.anisotropy >= 0 && m.anisotropy < 1,
          "simulate_glass: material.anisotropy must be in [0, 1), got ", m.anisotropy);
  require(finite(m.supportRadius) && m.supportRadius >= 1,
          "simulate_glass: material.support_radius must be >= 1 light pixel, got ", m.supportRadius);
  require(finite(m.featureScale) && m.featureScale > 0,
          "simulate_glass: material.feature_scale must be > 0, got ", m.featureScale);
  require(finite(m.transmittanceVariation) && m.transmittanceVariation >= 0 && m.transmittanceVariation < 1,
          "simulate_glass: material.transmittance_variation must be in [0, 1), got ", m.transmittanceVariation);
  require(finite(m.bubbleDensity) && m.bubbleDensity >= 0 && m.bubbleDensity <= 1000,
          "simulate_glass: material.bubble_density must be in [0, 1000] bubbles per 1000 light px, got ",
          m.bubbleDensity);
  require(m.bubbleDensity == 0 || (finite(m.bubbleRadius) && m.bubbleRadius > 0 && m.bubbleRadius <= 10),
          "simulate_glass: material.bubble_radius must be in (0, 10] light px, got ", m.bubbleRadius);
  require(finite(m.bubbleDisplacement) && m.bubbleDisplacement >= 0,
          "simulate_glass: material.bubble_displacement must be >= 0, got ", m.bubbleDisplacement);
  require(finite(m.bubbleLobeWeight) && m.bubbleLobeWeight >= 0,
          "simulate_glass: material.bubble_lobe_weight must be >= 0, got ", m.bubbleLobeWeight);
  require(finite(m.corrosionCoverage) && m.corrosionCoverage >= 0 && m.corrosionCoverage <= 1,
          "simulate_glass: material.corrosion_coverage must be in [0, 1], got ", m.corrosionCoverage);
  require(finite(m.corrosionStrength) && m.corrosionStrength >= 0 && m.corrosionStrength <= 1,
          "simulate_glass: material.corrosion_strength must be in [0, 1], got ", m.corrosionStrength);
  require(finite(m.shiftAmplitude) && m.shiftAmplitude >= 0,
          "simulate_glass: material.shift_amplitude must be >= 0, got ", m.shiftAmplitude);
  require(finite(l.paneSize) && l.paneSize >= 0, "simulate_glass: layout.pane_size must be >= 0 (0 = one pane), got ",
          l.paneSize);
  require(l.paneSize == 0 || l.paneSize >= 2, "simulate_glass: layout.pane_size must be 0 or >= 2 camera px, got ",
          l.paneSize);
  require(finite(l.leadWidth) && l.leadWidth >= 0, "simulate_glass: layout.lead_width must be >= 0, got ",
          l.leadWidth);
  require(finite(l.paintFraction) && l.paintFraction >= 0 && l.paintFraction <= 1,
          "simulate_glass: layout.paint_fraction must be in [0, 1], got ", l.paintFraction);
  require(finite(l.paintTransmittance) && l.paintTransmittance >= 0 && l.paintTransmittance <= 1,
          "simulate_glass: layout.paint_transmittance must be in [0, 1], got ", l.paintTransmittance);
  require(finite(l.paintScatter) && l.paintScatter >= 0, "simulate_glass: layout.paint_scatter must be >= 0, got ",
          l.paintScatter);
  require(!l.palette.empty(), "simulate_glass: layout.palette must hold at least one colour, got none");
  for (std::size_t k = 0; k < l.palette.size(); ++k)
    for (int c = 0; c < 3; ++c)
      require(finite(l.palette[k][c]) && l.palette[k][c] > 0 && l.palette[k][c] <= 1,
              "simulate_glass: layout.palette[", k, "][", c, "] must be a transmittance in (0, 1], got ",
              l.palette[k][c]);
}

}  // namespace

SimulatedGlass simulateGlass(const BandGeometry& g, int channels, const GlassMaterial& mat, const GlassLayout& lay,
                             int threads) {
  checkInputs(channels, mat, lay);
  const Size2 cam = g.camera();
  const int W = cam.width, H = cam.height, C = channels, w = g.window(), nu = g.nu();
  const Layout layout = makeLayout(g, mat, lay);

  // Smooth fields; light-plane ones in light px, the paint strokes in camera px.
  const double paintScale = lay.paneSize > 0 ? lay.paneSize / 4 : 8;
  std::vector<SmoothField> fields;
  for (int f = 0; f < FieldCount; ++f)
    fields.emplace_back(lay.seed, f, f == FPaint ? paintScale : mat.featureScale);
  const bool useField[FieldCount] = {mat.sigmaSpread > 0 && mat.sigma > 0,
                                     mat.anisotropy > 0 && mat.sigma > 0,
                                     mat.anisotropy > 0 && mat.sigma > 0,
                                     mat.corrosionCoverage > 0 && mat.corrosionStrength > 0,
                                     mat.shiftAmplitude > 0,
                                     mat.shiftAmplitude > 0,
                                     mat.transmittanceVariation > 0,
                                     lay.paintFraction > 0};
  // Coverage thresholds from normal quantiles (fields are marginally ≈ N(0, 1)).
  const double corrosionThreshold = normalQuantile(1 - mat.corrosionCoverage);
  const double paintThreshold = normalQuantile(0.5 * (1 + lay.paintFraction));

  // Per-channel pane colours.
  std::vector<std::array<double, 3>> colours = lay.palette;
  if (C == 1)
    for (auto& col : colours) col[0] = (col[0] + col[1] + col[2]) / 3;

  SimulatedGlass out;
  out.ltm = Ltm::zeros(g, C);
  out.labels = Image(H, W, 1);
  out.shifts = Image(H, W, 2);
  out.transmittance = Image(H, W, C);
  // Fields are sampled at light positions: along a row by constant steps for affine maps, pixel
  // by pixel for homographies and dense maps.
  const bool linearRows = g.isAffine();
  const double du = linearRows ? g.mapping().m[0] : 0, dv = linearRows ? g.mapping().m[3] : 0;

  const int nthreads = resolveThreads(threads);
  struct Work {
    std::vector<double> f[FieldCount];
    std::vector<double> kernel;
  };
  std::vector<Work> ws(nthreads);
  for (auto& wk : ws) {
    for (auto& f : wk.f) f.assign(std::size_t(W), 0.0);
    wk.kernel.resize(std::size_t(nu));
  }

  parallelFor(0, H, nthreads, [&](std::int64_t yy, int t) {
    const int y = int(yy);
    Work& wk = ws[t];
    KernelBuilder kb(w);
    const auto p0 = g.lightPosition(0, y);
    for (int f = 0; f < FieldCount; ++f) {
      if (!useField[f]) {
        std::fill(wk.f[f].begin(), wk.f[f].end(), 0.0);
        continue;
      }
      if (f == FPaint)
        fields[f].row(0.5, y + 0.5, 1, 0, W, wk.f[f].data());
      else if (linearRows)
        fields[f].row(p0[0], p0[1], du, dv, W, wk.f[f].data());
      else
        for (int x = 0; x < W; ++x) {
          const auto uv = g.lightPosition(x, y);
          wk.f[f][std::size_t(x)] = 0.0;
          if (g.seesLight(x, y)) fields[f].row(uv[0], uv[1], 0, 0, 1, wk.f[f].data() + x);
        }
    }
    for (int x = 0; x < W; ++x) {
      if (!g.seesLight(x, y)) continue;  // its row stays exactly 0
      const auto uv = g.lightPosition(x, y);
      const Anchor a = g.anchor(x, y);
      int colour = 0;
      bool lead = false;
      paneAt(layout, x + 0.5, y + 0.5, 0.5 * lay.leadWidth, colour, lead);
      const Bubble* bubble = (mat.bubbleDensity > 0 && !lead) ? bubbleAt(layout, uv[0], uv[1]) : nullptr;
      const bool painted = lay.paintFraction > 0 && std::fabs(wk.f[FPaint][x]) < paintThreshold;
      // Corrosion degree in [0, 1]: a ramp 0.5 std wide centred on the coverage threshold.
      double corrosion = 0;
      if (useField[FCorrosion])
        corrosion = std::clamp((wk.f[FCorrosion][x] - corrosionThreshold) / 0.5 + 0.5, 0.0, 1.0);
      const bool corroded = useField[FCorrosion] && wk.f[FCorrosion][x] > corrosionThreshold;

      // Surface shift, |s| < δ: a smooth 2-vector field f (components ≈ N(0, 1)) squashed into the
      // disc of radius δ as δ f / sqrt(1 + |f|²) (median |s| ≈ 0.76 δ).
      double su = 0, sv = 0;
      if (mat.shiftAmplitude > 0) {
        const double fu = wk.f[FShiftU][x], fv = wk.f[FShiftV][x];
        const double q = mat.shiftAmplitude / std::sqrt(1 + fu * fu + fv * fv);
        // Rounded to float like the reported `shifts`, so that they describe the PSF exactly.
        su = double(float(q * fu));
        sv = double(float(q * fv));
      }
      out.shifts.at(y, x, 0) = float(su);
      out.shifts.at(y, x, 1) = float(sv);
      out.labels.at(y, x, 0) = float(lead ? LabelLead
                                          : bubble ? LabelBubble
                                                   : painted ? LabelPaint : corroded ? LabelCorrosion : LabelGlass);

      // Transmittance per channel.
      double tr[3] = {0, 0, 0};
      if (!lead) {
        double f = 1;
        if (mat.transmittanceVariation > 0) f *= std::max(0.0, 1 + mat.transmittanceVariation * wk.f[FThickness][x]);
        f *= 1 - 0.5 * mat.corrosionStrength * corrosion;
        if (painted) f *= lay.paintTransmittance;
        for (int c = 0; c < C; ++c) tr[c] = std::clamp(colours[std::size_t(colour)][std::size_t(c)] * f, 0.0, 1.0);
      }
      bool anyLight = false;
      for (int c = 0; c < C; ++c) anyLight |= tr[c] > 0;
      if (!anyLight) continue;  // lead (or fully dark paint): the row stays exactly 0

      // PSF shape: σ (log-normal field, corrosion, paint), elongation and orientation.
      double sigma = mat.sigma;
      if (useField[FSigma]) sigma *= std::exp(mat.sigmaSpread * wk.f[FSigma][x] - 0.5 * mat.sigmaSpread * mat.sigmaSpread);
      sigma *= 1 + mat.corrosionStrength * corrosion;
      if (painted) sigma = std::sqrt(sigma * sigma + lay.paintScatter * lay.paintScatter);
      double ratio = 1, theta = 0;
      if (useField[FAniso]) {
        ratio = 1 + mat.anisotropy * normalCdf(wk.f[FAniso][x]);
        theta = 0.5 * kPi * wk.f[FOrient][x];
      }
      const double s1 = sigma * std::sqrt(ratio), s2 = sigma / std::sqrt(ratio);
      const bool delta = s2 < kMinSigma;
      double A = 0, B = 0, Cc = 0;
      if (!delta) precision(s1, s2, theta, A, B, Cc);

      // Centre relative to the anchor cell's corner.
      const double fx = uv[0] - a.x + su, fy = uv[1] - a.y + sv;
      std::fill(wk.kernel.begin(), wk.kernel.end(), 0.0);
      if (kb.setSupport(g, a, fx, fy, mat.supportRadius) == 0) continue;
      double lobe = 0;
      double lx = 0, ly = 0;
      if (bubble && mat.bubbleLobeWeight > 0) {
        // Lobe pointing away from the bubble centre (a diverging lens), biased by the bubble's own
        // direction so that the centre is well defined.
        double vx = (uv[0] - bubble->cx) / bubble->r + 0.5 * bubble->dx;
        double vy = (uv[1] - bubble->cy) / bubble->r + 0.5 * bubble->dy;
        const double nv = std::hypot(vx, vy);
        if (nv < 1e-9) {
          vx = bubble->dx;
          vy = bubble->dy;
        } else {
          vx /= nv;
          vy /= nv;
        }
        lobe = mat.bubbleLobeWeight;
        lx = fx + bubble->d * vx;
        ly = fy + bubble->d * vy;
      }
      kb.add(fx, fy, delta, A, B, Cc, 1 / (1 + lobe), wk.kernel.data());
      if (lobe > 0) {
        // A narrower lobe (σ × 0.8): the bubble focuses part of the light elsewhere.
        const double l1 = 0.8 * s1, l2 = 0.8 * s2;
        double la = 0, lb = 0, lc = 0;
        const bool ldelta = l2 < kMinSigma;
        if (!ldelta) precision(l1, l2, theta, la, lb, lc);
        kb.add(lx, ly, ldelta, la, lb, lc, lobe / (1 + lobe), wk.kernel.data());
      }
      double mass = 0;
      for (double v : wk.kernel) mass += v;
      if (!(mass > 0)) continue;
      for (int c = 0; c < C; ++c) {
        float* dst = out.ltm.weights(x, y, c);
        const double scale = tr[c] / mass;  // exact unit mass times the transmittance
        for (int k = 0; k < nu; ++k) dst[k] = float(wk.kernel[std::size_t(k)] * scale);
        out.transmittance.at(y, x, c) = float(tr[c]);
      }
    }
  });

  Metadata& md = out.ltm.metadata();
  md["method"] = std::string("simulated-glass");
  md["seed"] = std::int64_t(lay.seed);
  md["material"] = mat.describe();
  md["layout"] = lay.describe();
  return out;
}

}  // namespace vitrail
