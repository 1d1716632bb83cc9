// SPDX-License-Identifier: Apache-2.0
#include "vitrail/tiers/tiers.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <sstream>

#include <Eigen/Core>

#include "vitrail/recovery/sparse.h"
#include "vitrail/solvers/nnls.h"
#include "vitrail/relight/relight.h"

namespace vitrail {

namespace {

std::vector<std::uint64_t> startsFromCounts(const std::vector<std::uint32_t>& counts) {
  std::vector<std::uint64_t> starts(counts.size() + 1, 0);
  for (std::size_t r = 0; r < counts.size(); ++r) starts[r + 1] = starts[r] + counts[r];
  return starts;
}

// Bytes of pixel p's channel-c rows (all slots): as `t` holds them (native), or as the joined model
// (assembleTiers) holds them: code terms plus a row index, a banded row's non-zero cells
// counted as unit-cell terms.
std::size_t rowBytes(const Ltm& t, std::size_t p, int c, bool joined) {
  std::size_t b = 0;
  const int S = t.slots();
  if (t.kind() == LtmKind::Banded && !joined) return std::size_t(t.rowLength()) * sizeof(float);
  if (t.kind() == LtmKind::Banded) {
    const int W = t.geometry().camera().width;
    const float* row = t.weights(int(p % std::size_t(W)), int(p / std::size_t(W)), c);
    const std::size_t nnz = std::size_t(std::count_if(row, row + t.rowLength(), [](float v) { return v != 0.f; }));
    return nnz * sizeof(CodeTerm) + std::size_t(S) * sizeof(std::uint64_t);
  }
  for (int s = 0; s < S; ++s) {
    const std::size_t r = (p * t.channels() + c) * S + s;
    b += (t.rowStarts()[r + 1] - t.rowStarts()[r]) * sizeof(CodeTerm) + sizeof(std::uint64_t);
  }
  return b;
}

}  // namespace

const char* tierName(Tier tier) {
  switch (tier) {
    case Tier::Transmittance: return "transmittance";
    case Tier::Homogeneous: return "homogeneous";
    case Tier::Banded: return "banded";
    case Tier::Coded: return "coded";
  }
  return "?";
}

Tier tierFromName(const std::string& name) {
  for (Tier t : {Tier::Transmittance, Tier::Homogeneous, Tier::Banded, Tier::Coded})
    if (name == tierName(t)) return t;
  throw InvalidArgument("tier must be transmittance, homogeneous, banded or coded; got '" + name + "'");
}

std::string TierCandidate::label() const {
  if (tier == Tier::Banded) return detail::concat("banded w=", window);
  return tierName(tier);
}

Ltm fitTransmittance(const Ltm& ref, int threads) {
  const BandGeometry& g = ref.geometry();
  const int C = ref.channels(), S = ref.slots(), w = g.window(), nu = g.nu(), h = g.halfWindow();
  const Size2 cam = g.camera();
  const std::size_t rows = std::size_t(cam.area()) * C * S;
  std::vector<float> mass(rows, 0.f);
  std::vector<std::int8_t> dx(rows, 0), dy(rows, 0);
  parallelFor(0, cam.height, threads, [&](std::int64_t yy, int) {
    const int y = int(yy);
    std::vector<float> row(nu);
    for (int x = 0; x < cam.width; ++x) {
      const Anchor a = g.anchor(x, y);
      for (int c = 0; c < C; ++c)
        for (int s = 0; s < S; ++s) {
          ref.decodeRow(x, y, c, s, row.data());
          double m = 0, mi = 0, mj = 0;
          int best = -1;
          for (int k = 0; k < nu; ++k) {
            m += row[k];
            mi += double(row[k]) * (k / w);
            mj += double(row[k]) * (k % w);
            if (row[k] > 0 && (best < 0 || row[k] > row[best])) best = k;
          }
          const std::size_t r = ref.rowIndex(x, y, c, s);
          if (m <= 0 || best < 0) continue;
          // The cell nearest the centroid: where a transparent pane sends the pixel's light.
          int ci = int(std::lround(mi / m)), cj = int(std::lround(mj / m));
          if (!g.cellInside(a, ci, cj) || row[ci * w + cj] <= 0) ci = best / w, cj = best % w;
          mass[r] = float(m);
          dx[r] = std::int8_t(cj - h);
          dy[r] = std::int8_t(ci - h);
        }
    }
  });
  const bool allAnchored = std::all_of(dx.begin(), dx.end(), [](std::int8_t v) { return v == 0; }) &&
                           std::all_of(dy.begin(), dy.end(), [](std::int8_t v) { return v == 0; });
  Ltm out;
  if (allAnchored) {
    // w = 1: the row's mass on its anchor cell. Rows with no mass are 0 wherever the anchor is.
    const BandGeometry g1 = g.withWindow(1);
    out = Ltm::fromBand(g1, C, std::move(mass), ref.coupling());
  } else {
    auto atoms = std::make_shared<AtomSet>();
    atoms->count = 1;
    atoms->window = 1;
    atoms->atoms = {1.f};
    atoms->metadata["material"] = std::string("delta (transmittance tier)");
    std::vector<std::uint32_t> counts(rows);
    for (std::size_t r = 0; r < rows; ++r) counts[r] = mass[r] > 0 ? 1 : 0;
    std::vector<std::uint64_t> starts = startsFromCounts(counts);
    std::vector<CodeTerm> terms;
    terms.reserve(starts.back());
    for (std::size_t r = 0; r < rows; ++r)
      if (mass[r] > 0) terms.push_back(CodeTerm{0, dx[r], dy[r], mass[r]});
    out = Ltm::fromCodes(g, C, std::move(atoms), std::move(starts), std::move(terms), ref.coupling());
  }
  out.metadata() = ref.metadata();
  out.setColorSpace(ref.colorSpace());
  out.metadata()["tier"] = std::string("transmittance");
  return out;
}

Ltm fitHomogeneous(const Ltm& ref, const HomogeneousOptions& options) {
  require(ref.coupling() == Coupling::PerChannel, "fit_homogeneous: colour-coupled LTMs are not supported");
  require(options.phaseBins >= 1 && options.phaseBins <= 16, "fit_homogeneous: phase_bins must be in [1, 16], got ",
          options.phaseBins);
  require(options.iterations >= 1, "fit_homogeneous: iterations must be >= 1, got ", options.iterations);
  const BandGeometry& g = ref.geometry();
  const int C = ref.channels(), nu = g.nu(), h = g.halfWindow(), Q = options.phaseBins;
  const Size2 cam = g.camera(), lp = g.light();
  const std::size_t pixels = std::size_t(cam.area()), rows = pixels * C;

  // Sub-pixel phase of every pixel, compacted to the phases present.
  std::vector<int> phase(pixels);
  std::map<int, int> compact;
  std::vector<char> interior(pixels);
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x) {
      const auto uv = g.lightPosition(x, y);
      const double fu = uv[0] - std::floor(uv[0]), fv = uv[1] - std::floor(uv[1]);
      const int id = std::min(Q - 1, int(fv * Q)) * Q + std::min(Q - 1, int(fu * Q));
      const std::size_t p = std::size_t(y) * cam.width + x;
      phase[p] = compact.emplace(id, int(compact.size())).first->second;
      const Anchor a = g.anchor(x, y);
      interior[p] = a.x - h >= 0 && a.y - h >= 0 && a.x + h < lp.width && a.y + h < lp.height;
    }
  const int K = int(compact.size());

  // Rows decoded once (ν floats each) — the band, for coded references a decoded copy.
  const Ltm decoded = ref.kind() == LtmKind::Coded ? ref.decode() : Ltm();
  const Ltm& band = ref.kind() == LtmKind::Coded ? decoded : ref;
  auto rowOf = [&](std::size_t p, int c) { return band.band().data() + (p * C + c) * std::size_t(nu); };

  std::vector<double> t(rows, 0.0);
  for (std::size_t r = 0; r < rows; ++r) {
    const float* row = band.band().data() + r * nu;
    double m = 0;
    for (int k = 0; k < nu; ++k) m += row[k];
    t[r] = m;
  }
  std::vector<double> kernels(std::size_t(K) * nu, 0.0);
  const bool anyInterior = std::any_of(interior.begin(), interior.end(), [](char v) { return v != 0; });
  for (int it = 0; it < options.iterations; ++it) {
    // k_p = Σ t τ / Σ t² over the phase's rows (interior rows if there are any), then unit mass.
    std::fill(kernels.begin(), kernels.end(), 0.0);
    std::vector<double> norm(K, 0.0);
    for (std::size_t p = 0; p < pixels; ++p) {
      if (anyInterior && !interior[p]) continue;
      double* k = kernels.data() + std::size_t(phase[p]) * nu;
      for (int c = 0; c < C; ++c) {
        const double tr = t[p * C + c];
        if (tr <= 0) continue;
        const float* row = rowOf(p, c);
        for (int i = 0; i < nu; ++i) k[i] += tr * row[i];
        norm[phase[p]] += tr * tr;
      }
    }
    for (int q = 0; q < K; ++q) {
      double* k = kernels.data() + std::size_t(q) * nu;
      double mass = 0;
      for (int i = 0; i < nu; ++i) mass += (k[i] = std::max(0.0, k[i]));
      if (mass <= 0) {  // a phase seen only on empty rows: a delta at the anchor
        std::fill(k, k + nu, 0.0);
        k[h * g.window() + h] = 1.0;
      } else {
        for (int i = 0; i < nu; ++i) k[i] /= mass;
      }
    }
    // t = <τ, k> / <k, k> over the cells on the light plane, ≥ 0.
    parallelFor(0, cam.height, options.threads, [&](std::int64_t yy, int) {
      const int y = int(yy);
      for (int x = 0; x < cam.width; ++x) {
        const std::size_t p = std::size_t(y) * cam.width + x;
        const Anchor a = g.anchor(x, y);
        const double* k = kernels.data() + std::size_t(phase[p]) * nu;
        double kk = 0;
        std::vector<double> dots(C, 0.0);
        for (int i = 0; i < g.window(); ++i)
          for (int j = 0; j < g.window(); ++j) {
            if (!g.cellInside(a, i, j)) continue;
            const int cell = i * g.window() + j;
            kk += k[cell] * k[cell];
            for (int c = 0; c < C; ++c) dots[c] += k[cell] * rowOf(p, c)[cell];
          }
        for (int c = 0; c < C; ++c) t[p * C + c] = kk > 0 ? std::max(0.0, dots[c] / kk) : 0.0;
      }
    });
  }

  auto atoms = std::make_shared<AtomSet>();
  atoms->count = K;
  atoms->window = g.window();
  atoms->atoms.assign(kernels.begin(), kernels.end());
  atoms->metadata["material"] = std::string("homogeneous PSF per sub-pixel phase");
  atoms->metadata["phase_bins"] = std::int64_t(Q);
  std::vector<std::uint32_t> counts(rows);
  for (std::size_t r = 0; r < rows; ++r) counts[r] = float(t[r]) > 0.f ? 1 : 0;
  std::vector<std::uint64_t> starts = startsFromCounts(counts);
  std::vector<CodeTerm> terms;
  terms.reserve(starts.back());
  for (std::size_t r = 0; r < rows; ++r)
    if (counts[r]) terms.push_back(CodeTerm{std::uint16_t(phase[r / C]), 0, 0, float(t[r])});
  Ltm out = Ltm::fromCodes(g, C, std::move(atoms), std::move(starts), std::move(terms));
  out.metadata() = ref.metadata();
  out.setColorSpace(ref.colorSpace());
  out.metadata()["tier"] = std::string("homogeneous");
  out.metadata()["psf_phases"] = std::int64_t(K);
  return out;
}

namespace {

// Sub-pixel phase of every camera pixel (`phaseBins` bins an axis), compacted to those present.
std::vector<int> pixelPhases(const BandGeometry& g, int Q, int& count) {
  const Size2 cam = g.camera();
  std::vector<int> phase(std::size_t(cam.area()));
  std::map<int, int> compact;
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x) {
      const auto uv = g.lightPosition(x, y);
      const double fu = uv[0] - std::floor(uv[0]), fv = uv[1] - std::floor(uv[1]);
      const int id = std::min(Q - 1, int(fv * Q)) * Q + std::min(Q - 1, int(fu * Q));
      phase[std::size_t(y) * cam.width + x] = compact.emplace(id, int(compact.size())).first->second;
    }
  count = int(compact.size());
  return phase;
}

// L_n: ν × P, the light of window n's cells in every frame (0 off the plane).
void windowLight(const BandGeometry& g, ConstStackView L, Anchor a, int lc, Eigen::MatrixXd& Ln) {
  const int w = g.window();
  Ln.setZero(g.nu(), L.count);
  for (int i = 0; i < w; ++i)
    for (int j = 0; j < w; ++j) {
      const std::int64_t m = g.lightIndex(a, i, j);
      if (m < 0) continue;
      const int u = int(m % g.light().width), v = int(m / g.light().width);
      for (int p = 0; p < L.count; ++p) Ln(i * w + j, p) = L.at(p, v, u, lc);
    }
}

}  // namespace

Ltm fitHomogeneousFromData(ConstStackView Y, ConstStackView L, const BandGeometry& g, const HomogeneousOptions& options) {
  require(options.phaseBins >= 1 && options.phaseBins <= 16, "fit_homogeneous_from_data: phase_bins must be in [1, 16], got ",
          options.phaseBins);
  require(options.iterations >= 1, "fit_homogeneous_from_data: iterations must be >= 1, got ", options.iterations);
  require(Y.count >= 1 && Y.count == L.count, "fit_homogeneous_from_data: ", Y.count, " observation(s) for ", L.count,
          " illumination(s)");
  require(Y.width == g.camera().width && Y.height == g.camera().height, "fit_homogeneous_from_data: observations are ",
          Y.width, "x", Y.height, " but the camera is ", g.camera().width, "x", g.camera().height);
  require(L.width == g.light().width && L.height == g.light().height, "fit_homogeneous_from_data: illuminations are ",
          L.width, "x", L.height, " but the light plane is ", g.light().width, "x", g.light().height);
  require(L.channels == Y.channels || L.channels == 1, "fit_homogeneous_from_data: illuminations have ", L.channels,
          " channel(s); expected ", Y.channels, " or 1");
  for (std::size_t i = 0; i < Y.frameStride() * Y.count; ++i)
    require(std::isfinite(Y.data[i]), "fit_homogeneous_from_data: observation value ", i % Y.frameStride(), " of frame ",
            i / Y.frameStride(), " is not finite");
  for (std::size_t i = 0; i < L.frameStride() * L.count; ++i)
    require(std::isfinite(L.data[i]), "fit_homogeneous_from_data: illumination value ", i % L.frameStride(), " of frame ",
            i / L.frameStride(), " is not finite");
  const int C = Y.channels, nu = g.nu(), P = Y.count, h = g.halfWindow();
  const Size2 cam = g.camera();
  const std::size_t pixels = std::size_t(cam.area());
  int K = 0;
  const std::vector<int> phase = pixelPhases(g, options.phaseBins, K);
  // Start from the transmittance model (a delta at the anchor): t is then a plain projection.
  Eigen::MatrixXd kernels = Eigen::MatrixXd::Zero(nu, K);
  kernels.row(h * g.window() + h).setOnes();
  std::vector<double> t(pixels * C, 0.0);
  const int T = resolveThreads(options.threads);
  double objective = 0;
  for (int it = 0; it <= options.iterations; ++it) {
    // t-step (every row), and the k-step's normal equations per phase, per thread.
    std::vector<Eigen::MatrixXd> G(std::size_t(T) * K, Eigen::MatrixXd::Zero(nu, nu));
    std::vector<Eigen::VectorXd> b(std::size_t(T) * K, Eigen::VectorXd::Zero(nu));
    std::vector<double> obj(T, 0.0);
    const bool last = it == options.iterations;
    parallelFor(0, cam.height, T, [&](std::int64_t yy, int th) {
      const int y = int(yy);
      Eigen::MatrixXd Ln;
      Eigen::VectorXd yv(P), z(P);
      for (int x = 0; x < cam.width; ++x) {
        const std::size_t p = std::size_t(y) * cam.width + x;
        const int q = phase[p];
        const Anchor a = g.anchor(x, y);
        int loaded = -1;
        double tt = 0;
        Eigen::VectorXd ty = Eigen::VectorXd::Zero(P);
        for (int c = 0; c < C; ++c) {
          const int lc = L.channels == 1 ? 0 : c;
          if (loaded != lc) {
            if (loaded >= 0 && tt > 0) {  // flush the previous light channel's sums
              G[std::size_t(th) * K + q].noalias() += tt * Ln * Ln.transpose();
              b[std::size_t(th) * K + q].noalias() += Ln * ty;
              tt = 0;
              ty.setZero();
            }
            windowLight(g, L, a, lc, Ln);
            loaded = lc;
          }
          for (int f = 0; f < P; ++f) yv[f] = Y.at(f, y, x, c);
          z.noalias() = Ln.transpose() * kernels.col(q);
          const double zz = z.squaredNorm();
          const double tv = zz > 0 ? std::max(0.0, yv.dot(z) / zz) : 0.0;
          t[p * C + c] = tv;
          obj[th] += 0.5 * (yv - tv * z).squaredNorm();
          tt += tv * tv;
          ty += tv * yv;
        }
        if (!last && loaded >= 0 && tt > 0) {
          G[std::size_t(th) * K + q].noalias() += tt * Ln * Ln.transpose();
          b[std::size_t(th) * K + q].noalias() += Ln * ty;
        }
      }
    });
    objective = 0;
    for (double o : obj) objective += o;
    if (last) break;
    // k-step: exact NNLS per phase, then unit mass (t absorbs the scale at the next t-step).
    for (int q = 0; q < K; ++q) {
      Eigen::MatrixXd Gq = Eigen::MatrixXd::Zero(nu, nu);
      Eigen::VectorXd bq = Eigen::VectorXd::Zero(nu);
      for (int th = 0; th < T; ++th) {
        Gq += G[std::size_t(th) * K + q];
        bq += b[std::size_t(th) * K + q];
      }
      if (Gq.trace() <= 0) continue;
      Eigen::VectorXd k = kernels.col(q);
      NnlsSolver solver(Gq);
      solver.solve(bq, k, true);
      const double mass = k.sum();
      if (mass > 0) kernels.col(q) = k / mass;
    }
  }
  auto atoms = std::make_shared<AtomSet>();
  atoms->count = K;
  atoms->window = g.window();
  atoms->atoms.resize(std::size_t(K) * nu);
  for (int q = 0; q < K; ++q)
    for (int i = 0; i < nu; ++i) atoms->atoms[std::size_t(q) * nu + i] = float(kernels(i, q));
  atoms->metadata["material"] = std::string("homogeneous PSF per sub-pixel phase (from data)");
  atoms->metadata["phase_bins"] = std::int64_t(options.phaseBins);
  const std::size_t rows = pixels * C;
  std::vector<std::uint32_t> counts(rows);
  for (std::size_t r = 0; r < rows; ++r) counts[r] = float(t[r]) > 0.f ? 1 : 0;
  std::vector<std::uint64_t> starts = startsFromCounts(counts);
  std::vector<CodeTerm> terms;
  terms.reserve(starts.back());
  for (std::size_t r = 0; r < rows; ++r)
    if (counts[r]) terms.push_back(CodeTerm{std::uint16_t(phase[r / C]), 0, 0, float(t[r])});
  Ltm out = Ltm::fromCodes(g, C, std::move(atoms), std::move(starts), std::move(terms));
  out.metadata()["method"] = std::string("homogeneous-from-data: alternating NNLS");
  out.metadata()["tier"] = std::string("homogeneous");
  out.metadata()["patterns"] = std::int64_t(P);
  out.metadata()["iterations"] = std::int64_t(options.iterations);
  out.metadata()["objective"] = objective;
  out.metadata()["psf_phases"] = std::int64_t(K);
  return out;
}

Ltm fitBanded(const Ltm& ref, int window, int threads) {
  const BandGeometry& g = ref.geometry();
  require(window >= 1 && window % 2 == 1 && window <= g.window(), "fit_banded: window must be odd and in [1, ",
          g.window(), "], got ", window);
  const int C = ref.channels(), S = ref.slots(), w = g.window(), nu = g.nu(), off = (w - window) / 2;
  const BandGeometry gb = g.withWindow(window);
  Ltm out = Ltm::zeros(gb, C, ref.coupling());
  parallelFor(0, g.camera().height, threads, [&](std::int64_t yy, int) {
    const int y = int(yy);
    std::vector<float> row(nu);
    for (int x = 0; x < g.camera().width; ++x)
      for (int c = 0; c < C; ++c)
        for (int s = 0; s < S; ++s) {
          ref.decodeRow(x, y, c, s, row.data());
          double full = 0, kept = 0;
          for (int k = 0; k < nu; ++k) full += row[k];
          float* dst = out.weights(x, y, c) + std::size_t(s) * window * window;
          for (int i = 0; i < window; ++i)
            for (int j = 0; j < window; ++j) kept += (dst[i * window + j] = row[(i + off) * w + j + off]);
          // Keep the row's mass (its transmittance): what smooth light sees.
          const float scale = kept > 0 ? float(full / kept) : 0.f;
          for (int k = 0; k < window * window; ++k) dst[k] *= scale;
        }
  });
  out.metadata() = ref.metadata();
  out.setColorSpace(ref.colorSpace());
  out.metadata()["tier"] = std::string("banded");
  return out;
}

Ltm fitCoded(const Ltm& ref, const Dictionary& dict, const CodingOptions& coding) {
  require(!dict.empty(), "fit_coded: the dictionary is empty");
  const BandGeometry& g = ref.geometry();
  require(dict.window() == g.window(), "fit_coded: the dictionary's atoms are ", dict.window(), "x", dict.window(),
          " but the LTM's window is ", g.window());
  const int C = ref.channels(), S = ref.slots(), nu = g.nu(), K = dict.size();
  const std::size_t rows = std::size_t(g.cameraPixels()) * C * S;
  std::vector<std::uint32_t> counts(rows, 0);
  std::vector<CodeTerm> terms;
  const std::size_t block = 4096;
  std::vector<float> signals;
  for (std::size_t r0 = 0; r0 < rows; r0 += block) {
    const std::size_t n = std::min(block, rows - r0);
    signals.assign(n * nu, 0.f);
    for (std::size_t r = r0; r < r0 + n; ++r) {
      const std::size_t s = r % S, c = (r / S) % C, p = r / (std::size_t(S) * C);
      const int x = int(p % g.camera().width), y = int(p / g.camera().width);
      ref.decodeRow(x, y, int(c), int(s), signals.data() + (r - r0) * nu);
    }
    const std::vector<float> codes = encode(dict, signals.data(), std::int64_t(n), coding);
    for (std::size_t i = 0; i < n; ++i) {
      const float* a = codes.data() + i * K;
      const float top = *std::max_element(a, a + K);
      for (int k = 0; k < K; ++k)
        if (a[k] > 0 && a[k] >= 1e-6f * top) {
          terms.push_back(CodeTerm{std::uint16_t(k), 0, 0, a[k]});
          ++counts[r0 + i];
        }
    }
  }
  Ltm out = Ltm::fromCodes(g, C, atomSetOf(dict), startsFromCounts(counts), std::move(terms), ref.coupling());
  out.metadata() = ref.metadata();
  out.setColorSpace(ref.colorSpace());
  out.metadata()["tier"] = std::string("coded");
  return out;
}

Tier TierReport::tierAt(int x, int y) const {
  require(tileSize > 0 && x >= 0 && y >= 0 && x / tileSize < tilesX && y / tileSize < tilesY,
          "TierReport.tier_at: pixel (", x, ", ", y, ") outside the tiled camera");
  return candidates[std::size_t(tiles[std::size_t(y / tileSize) * tilesX + x / tileSize].chosen)].tier;
}

std::array<int, 4> TierReport::counts() const {
  std::array<int, 4> n{0, 0, 0, 0};
  for (const TileTier& t : tiles) ++n[std::size_t(candidates[std::size_t(t.chosen)].tier)];
  return n;
}

std::string TierReport::describe() const {
  std::ostringstream os;
  os << "tiers: " << tilesX << "x" << tilesY << " tiles of " << tileSize << " px, tolerance " << minSnrDb << " dB\n";
  std::vector<int> chosen(candidates.size(), 0);
  for (const TileTier& t : tiles) ++chosen[std::size_t(t.chosen)];
  for (std::size_t i = 0; i < candidates.size(); ++i)
    os << "  " << candidates[i].label() << ": " << candidates[i].bytes << " B, relit SNR " << candidates[i].snrDb
       << " dB, chosen for " << chosen[i] << " tile(s)\n";
  os << "  chosen: " << chosenBytes << " B of rows against " << referenceBytes << " B for the reference";
  return os.str();
}

namespace {

struct CandidateSpec {
  Tier tier;
  int window;
};

std::vector<CandidateSpec> candidateSpecs(const Ltm& ref, const TierOptions& options, const Dictionary* dict) {
  std::vector<CandidateSpec> specs{{Tier::Transmittance, 1}};
  if (ref.coupling() == Coupling::PerChannel) specs.push_back({Tier::Homogeneous, ref.geometry().window()});
  std::vector<int> windows = options.bandWindows;
  if (windows.empty())
    for (int w = 3; w <= ref.geometry().window(); w += 2) windows.push_back(w);
  std::sort(windows.begin(), windows.end());
  windows.erase(std::unique(windows.begin(), windows.end()), windows.end());
  for (int w : windows) {
    require(w >= 1 && w % 2 == 1 && w <= ref.geometry().window(), "choose_tiers: band window ", w,
            " must be odd and at most the LTM's window ", ref.geometry().window());
    specs.push_back({Tier::Banded, w});
  }
  if (ref.kind() == LtmKind::Coded || (dict && !dict->empty() && dict->window() == ref.geometry().window()))
    specs.push_back({Tier::Coded, ref.geometry().window()});
  return specs;
}

}  // namespace

Ltm buildCandidate(const Ltm& ref, const TierCandidate& cand, const TierOptions& options, const Dictionary* dict) {
  switch (cand.tier) {
    case Tier::Transmittance: return fitTransmittance(ref, options.threads);
    case Tier::Homogeneous: {
      HomogeneousOptions h = options.homogeneous;
      h.threads = options.threads;
      return fitHomogeneous(ref, h);
    }
    case Tier::Banded:
      if (cand.window == ref.geometry().window()) return ref.decode();
      return fitBanded(ref, cand.window, options.threads);
    case Tier::Coded:
      if (ref.kind() == LtmKind::Coded) return ref;
      require(dict != nullptr, "build_candidate: the coded tier of a banded LTM needs a dictionary");
      {
        CodingOptions c = options.coding;
        c.threads = options.threads;
        return fitCoded(ref, *dict, c);
      }
  }
  throw InvalidArgument("build_candidate: unknown tier");
}

TierReport chooseTiers(const Ltm& ref, ConstStackView heldOut, const TierOptions& options, const Dictionary* dict) {
  const BandGeometry& g = ref.geometry();
  require(heldOut.count >= 1, "choose_tiers: at least one held-out illumination is needed, got ", heldOut.count);
  require(heldOut.width == g.light().width && heldOut.height == g.light().height, "choose_tiers: held-out lights are ",
          heldOut.width, "x", heldOut.height, " but the LTM's light plane is ", g.light().width, "x", g.light().height);
  require(heldOut.channels == ref.channels() || heldOut.channels == 1, "choose_tiers: held-out lights have ",
          heldOut.channels, " channel(s); expected ", ref.channels(), " or 1");
  require(options.tileSize >= 1, "choose_tiers: tile size must be >= 1, got ", options.tileSize);
  require(std::isfinite(options.minSnrDb), "choose_tiers: min_snr_db must be finite, got ", options.minSnrDb);
  for (std::size_t i = 0; i < heldOut.frameStride() * heldOut.count; ++i)
    require(std::isfinite(heldOut.data[i]), "choose_tiers: held-out light value ", i % heldOut.frameStride(),
            " of frame ", i / heldOut.frameStride(), " is not finite");

  const Size2 cam = g.camera();
  const int C = ref.channels(), T = options.tileSize;
  TierReport rep;
  rep.tileSize = T;
  rep.tilesX = (cam.width + T - 1) / T;
  rep.tilesY = (cam.height + T - 1) / T;
  rep.minSnrDb = options.minSnrDb;
  rep.tiles.resize(std::size_t(rep.tilesX) * rep.tilesY);
  for (int ty = 0; ty < rep.tilesY; ++ty)
    for (int tx = 0; tx < rep.tilesX; ++tx) {
      TileTier& t = rep.tiles[std::size_t(ty) * rep.tilesX + tx];
      t.x0 = tx * T;
      t.y0 = ty * T;
      t.width = std::min(T, cam.width - t.x0);
      t.height = std::min(T, cam.height - t.y0);
    }
  auto tileOf = [&](int x, int y) { return std::size_t(y / T) * rep.tilesX + x / T; };

  const std::vector<CandidateSpec> specs = candidateSpecs(ref, options, dict);
  ProgressTracker tracker(std::int64_t(specs.size()) + 1, options.progress);
  const ImageStack yRef = relightStack(ref, heldOut, options.threads);
  tracker.advance(1);
  tracker.throwIfCancelled("choose_tiers");
  const std::size_t frame = std::size_t(cam.area()) * C;
  std::vector<double> signal(rep.tiles.size(), 0.0);
  for (int p = 0; p < heldOut.count; ++p)
    for (int y = 0; y < cam.height; ++y)
      for (int x = 0; x < cam.width; ++x)
        for (int c = 0; c < C; ++c) {
          const double v = yRef.data()[p * frame + (std::size_t(y) * cam.width + x) * C + c];
          signal[tileOf(x, y)] += v * v;
        }
  for (std::size_t p = 0; p < std::size_t(cam.area()); ++p)
    for (int c = 0; c < C; ++c) rep.referenceBytes += rowBytes(ref, p, c, false);

  double totalSignal = 0;
  for (double s : signal) totalSignal += s;
  auto snr = [](double sig, double err) {
    if (err <= 0) return std::numeric_limits<double>::infinity();
    if (sig <= 0) return -std::numeric_limits<double>::infinity();
    return 10 * std::log10(sig / err);
  };
  for (const CandidateSpec& spec : specs) {
    TierCandidate cand;
    cand.tier = spec.tier;
    cand.window = spec.window;
    const Ltm model = buildCandidate(ref, cand, options, dict);
    cand.window = spec.tier == Tier::Banded ? spec.window : model.geometry().window();
    cand.bytes = model.bandBytes();
    const ImageStack y = relightStack(model, heldOut, options.threads);
    std::vector<double> err(rep.tiles.size(), 0.0);
    std::vector<std::size_t> bytes(rep.tiles.size(), 0);
    for (int p = 0; p < heldOut.count; ++p)
      for (int yy = 0; yy < cam.height; ++yy)
        for (int x = 0; x < cam.width; ++x)
          for (int c = 0; c < C; ++c) {
            const std::size_t i = p * frame + (std::size_t(yy) * cam.width + x) * C + c;
            const double d = double(y.data()[i]) - yRef.data()[i];
            err[tileOf(x, yy)] += d * d;
          }
    for (int yy = 0; yy < cam.height; ++yy)
      for (int x = 0; x < cam.width; ++x)
        for (int c = 0; c < C; ++c) bytes[tileOf(x, yy)] += rowBytes(model, std::size_t(yy) * cam.width + x, c, true);
    double totalErr = 0;
    for (std::size_t t = 0; t < rep.tiles.size(); ++t) {
      rep.tiles[t].snrDb.push_back(snr(signal[t], err[t]));
      rep.tiles[t].bytes.push_back(bytes[t]);
      totalErr += err[t];
    }
    cand.snrDb = snr(totalSignal, totalErr);
    rep.candidates.push_back(cand);
    tracker.advance(1);
    tracker.throwIfCancelled("choose_tiers");
  }
  // Per tile: the cheapest within tolerance (ties: the lower tier); none: the most accurate.
  for (TileTier& t : rep.tiles) {
    int best = -1;
    for (std::size_t i = 0; i < rep.candidates.size(); ++i)
      if (t.snrDb[i] >= options.minSnrDb && (best < 0 || t.bytes[i] < t.bytes[std::size_t(best)])) best = int(i);
    if (best < 0)
      best = int(std::max_element(t.snrDb.begin(), t.snrDb.end()) - t.snrDb.begin());
    t.chosen = best;
    rep.chosenBytes += t.bytes[std::size_t(best)];
  }
  tracker.finish();
  tracker.throwIfCancelled("choose_tiers");
  return rep;
}

Ltm assembleTiers(const Ltm& ref, const TierReport& report, const TierOptions& options, const Dictionary* dict) {
  const char* who = "assemble_tiers";
  const BandGeometry& g = ref.geometry();
  const int W = g.camera().width, H = g.camera().height, C = ref.channels(), S = ref.slots(), w = g.window();
  const int ts = report.tileSize;
  require(ts >= 1 && report.tilesX == (W + ts - 1) / ts && report.tilesY == (H + ts - 1) / ts &&
              report.tiles.size() == std::size_t(report.tilesX) * report.tilesY,
          who, ": the report's ", report.tilesX, "x", report.tilesY, " tiles of ", ts, " pixels do not cover the ",
          W, "x", H, " camera of the reference");
  const std::size_t nc = report.candidates.size();
  std::vector<std::optional<Ltm>> models(nc);
  for (const TileTier& t : report.tiles) {
    require(t.chosen >= 0 && std::size_t(t.chosen) < nc, who, ": tile at (", t.x0, ", ", t.y0, ") chose candidate ",
            t.chosen, " of ", nc);
    if (models[std::size_t(t.chosen)]) continue;
    Ltm m = buildCandidate(ref, report.candidates[std::size_t(t.chosen)], options, dict);
    require(m.geometry().camera() == g.camera() && m.channels() == C && m.slots() == S && m.geometry().window() <= w,
            who, ": candidate ", report.candidates[std::size_t(t.chosen)].label(), " does not match the reference");
    models[std::size_t(t.chosen)] = std::move(m);
  }

  // The merged atoms, w x w each: (candidate, atom, dx, dy) placed, or (-1, cell) unit cells.
  auto atoms = std::make_shared<AtomSet>();
  atoms->window = w;
  std::map<std::array<int, 4>, std::uint16_t> index;
  const auto atomFor = [&](const std::array<int, 4>& key, const std::function<void(float*)>& fill) {
    const auto it = index.find(key);
    if (it != index.end()) return it->second;
    if (atoms->count >= 65535)
      throw OutOfRange(detail::concat(who, ": the tiles need more than 65535 distinct placed atoms"));
    atoms->atoms.resize(atoms->atoms.size() + std::size_t(w) * w, 0.f);
    fill(atoms->atoms.data() + std::size_t(atoms->count) * w * w);
    return index[key] = std::uint16_t(atoms->count++);
  };
  std::vector<std::uint64_t> starts{0};
  std::vector<CodeTerm> terms;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const int chosen = report.tiles[std::size_t(y / ts) * report.tilesX + x / ts].chosen;
      const Ltm& m = *models[std::size_t(chosen)];
      const int wm = m.geometry().window();
      for (int c = 0; c < C; ++c)
        for (int s = 0; s < S; ++s) {
          if (m.kind() == LtmKind::Banded) {
            const int o = (w - wm) / 2;
            const float* row = m.weights(x, y, c) + std::size_t(s) * wm * wm;
            for (int i = 0; i < wm; ++i)
              for (int j = 0; j < wm; ++j) {
                const float v = row[i * wm + j];
                if (v == 0.f) continue;
                const int cell = (i + o) * w + j + o;
                terms.push_back({atomFor({-1, cell, 0, 0}, [&](float* a) { a[cell] = 1.f; }), 0, 0, v});
              }
          } else {
            const AtomSet& src = m.atoms();
            const int wa = src.window, o = (w - wm) / 2 + m.atomOffset();
            const std::size_t r = m.rowIndex(x, y, c, s);
            for (const CodeTerm* e = m.termsBegin(r); e != m.termsEnd(r); ++e) {
              const auto place = [&](float* a) {
                const float* at = src.atom(e->atom);
                for (int i = 0; i < wa; ++i)
                  for (int j = 0; j < wa; ++j) a[(i + o + e->dy) * w + j + o + e->dx] = at[i * wa + j];
              };
              terms.push_back({atomFor({chosen, e->atom, e->dx, e->dy}, place), 0, 0, e->weight});
            }
          }
          starts.push_back(terms.size());
        }
    }
  if (atoms->count == 0) {  // no terms at all: one unit cell keeps the atom set valid
    atoms->atoms.assign(std::size_t(w) * w, 0.f);
    atoms->atoms[std::size_t(w * w / 2)] = 1.f;
    atoms->count = 1;
  }
  atoms->metadata["source"] = std::string("assemble_tiers: placed atoms of the chosen tier models");
  Ltm out = Ltm::fromCodes(g, C, std::move(atoms), std::move(starts), std::move(terms), ref.coupling());
  Metadata md = ref.metadata();
  std::string map;
  for (const TileTier& t : report.tiles) map += "thbc"[int(report.candidates[std::size_t(t.chosen)].tier)];
  md["model"] = std::string("tiers");
  md["tier_tile_size"] = std::int64_t(ts);
  md["tier_map"] = map;
  md["tier_min_snr_db"] = report.minSnrDb;
  const auto counts = report.counts();
  for (int t = 0; t < 4; ++t) md[std::string("tier_tiles_") + tierName(Tier(t))] = std::int64_t(counts[std::size_t(t)]);
  out.metadata() = std::move(md);
  out.setColorSpace(ref.colorSpace());
  return out;
}

}  // namespace vitrail
