// SPDX-License-Identifier: Apache-2.0
#include "vitrail/relight/prepared.h"

#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>
#include <sstream>
#include <type_traits>
#include <vector>

#include "kernels.h"
#include "light_planes.h"
#include "vitrail/model/parallel.h"
#include "vitrail/relight/relight.h"

namespace vitrail {

namespace {

using namespace relight_kernels;
using detail::checkLight;
using detail::frameThreads;
using detail::PaddedLight;

// Every p×p patch whose top-left (padded coordinates) is (i, j), for i < dh, j < dw, laid out
// as a (dh dw) × q row-major matrix (q ≥ p², the tail zero).
void patchMatrix(const float* plane, int stride, int dw, int dh, int p, std::size_t q, float* out, int threads) {
  parallelFor(0, dh, threads, [&](std::int64_t v, int) {
    for (int u = 0; u < dw; ++u) {
      float* dst = out + (std::size_t(v) * dw + u) * q;
      for (int i = 0; i < p; ++i)
        for (int j = 0; j < p; ++j) dst[i * p + j] = plane[(std::size_t(v) + i) * stride + u + j];
      for (std::size_t k = std::size_t(p) * p; k < q; ++k) dst[k] = 0.f;
    }
  });
}

using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// out (m × n) = a (m × k) · b (k × n), all row-major, in row blocks over the threads.
void gemm(const float* a, const float* b, float* out, std::int64_t m, int k, int n, int threads) {
  const std::int64_t block = 2048;
  const std::int64_t blocks = (m + block - 1) / block;
  Eigen::Map<const RowMatrix> B(b, k, n);
  parallelFor(0, blocks, threads, [&](std::int64_t bi, int) {
    const std::int64_t r0 = bi * block, rows = std::min(block, m - r0);
    Eigen::Map<const RowMatrix> A(a + r0 * k, rows, k);
    Eigen::Map<RowMatrix> C(out + r0 * n, rows, n);
    C.noalias() = A * B;
  });
}

constexpr std::int32_t kOutside = std::numeric_limits<std::int32_t>::min();

// The w×w row (S ν floats for all slots) of a coded row, shifted atoms placed without clipping:
// cells outside the light plane meet zero light in every per-frame layout, exactly as relight().
void decodeUnclipped(const Ltm& t, std::size_t r, float* row) {
  const int w = t.geometry().window(), wd = t.atoms().window, o = t.atomOffset();
  std::fill(row, row + t.geometry().nu(), 0.f);
  for (const CodeTerm* e = t.termsBegin(r); e != t.termsEnd(r); ++e) {
    const float* atom = t.atoms().atom(e->atom);
    for (int i = 0; i < wd; ++i)
      for (int j = 0; j < wd; ++j) row[(i + o + e->dy) * w + j + o + e->dx] += e->weight * atom[i * wd + j];
  }
}

}  // namespace

const char* relightPathName(RelightPath path) {
  switch (path) {
    case RelightPath::Auto: return "auto";
    case RelightPath::Codes: return "codes";
    case RelightPath::Band: return "band";
    case RelightPath::Planes: return "planes";
    case RelightPath::Basis: return "basis";
  }
  return "?";
}

const char* relightPrecisionName(RelightPrecision precision) {
  switch (precision) {
    case RelightPrecision::Float32: return "float32";
    case RelightPrecision::Float16: return "float16";
    case RelightPrecision::Int8: return "int8";
  }
  return "?";
}

RelightPrecision relightPrecisionFromName(const std::string& name) {
  if (name == "float32" || name == "f32") return RelightPrecision::Float32;
  if (name == "float16" || name == "f16" || name == "half") return RelightPrecision::Float16;
  if (name == "int8") return RelightPrecision::Int8;
  throw InvalidArgument(detail::concat("precision must be one of float32, float16, int8; got '", name, "'"));
}

RelightPath relightPathFromName(const std::string& name) {
  for (RelightPath p : {RelightPath::Auto, RelightPath::Codes, RelightPath::Band, RelightPath::Planes, RelightPath::Basis})
    if (name == relightPathName(p)) return p;
  throw InvalidArgument(detail::concat("relight path must be one of auto, codes, band, planes, basis; got '", name, "'"));
}

double RelightCosts::of(RelightPath p) const {
  switch (p) {
    case RelightPath::Codes: return codes;
    case RelightPath::Band: return band;
    case RelightPath::Planes: return planes;
    case RelightPath::Basis: return basis;
    default: return std::numeric_limits<double>::infinity();
  }
}

struct PreparedRelighter::Impl {
  BandGeometry g;
  int C = 0, S = 0, nu = 0, w = 0, h = 0;
  std::int64_t rows = 0;
  RelightPath path = RelightPath::Auto;
  RelightPrecision precision = RelightPrecision::Float32;
  int threads = 0;
  RelightCosts costs;

  std::vector<std::int32_t> anchorX, anchorY;  // per pixel; kOutside when outside the plane
  struct OutsideRows {
    int x = 0, y = 0;
    Anchor a;
    std::vector<float> weights;  // C S ν, clipped
  };
  std::vector<OutsideRows> outside;
  std::vector<std::size_t> blind;  // pixels that see no light plane: always 0

  std::shared_ptr<const Ltm> codes;     // Codes
  std::vector<float> band32;            // Band / Basis coefficients, float32
  std::vector<std::uint16_t> band16;    // ... float16
  int rowWidth = 0;                     // floats a row in band32/band16: ν (Band) or r (Basis)

  // Band: rows grouped by anchor, so a frame gathers each light window once and streams the
  // rows that read it. Row k·C·S + c·S + s belongs to pixel groupPixels[k]. A group keeps only
  // the cells some of its rows weigh (the union of their supports: exact, fewer bytes).
  std::vector<std::uint32_t> groupStart;   // per anchor v·W_l + u (H_l W_l + 1 entries)
  std::vector<std::uint32_t> groupPixels;  // in-plane camera pixels y·W_c + x, by anchor
  std::vector<std::uint32_t> cellStart;    // per anchor: its kept cells in cellOffsets
  std::vector<std::uint32_t> cellOffsets;  // kept cell (i, j) as i·(W_l + 2h) + j in the padded light
  std::vector<std::uint64_t> groupRowStart;  // per anchor: first element of its rows
  std::vector<std::uint8_t> band8;         // Int8 codes, n_a a row, packed, + rowWidth bytes of slack
  std::vector<float> rowStep, rowLow;      // Int8: ŵ = low + step·q; rowLow empty when every low is 0

  std::vector<float> basisT;  // Basis: Vᵀ, ν × r row-major
  int rank = 0;
  double basisError = 0;

  std::vector<float> atomsT;  // Planes: Dᵀ of the used atoms, w_d² × K_u row-major
  int wd = 0, o = 0, usedAtoms = 0;
  std::vector<std::uint32_t> planeStart;
  struct PlaneTerm {
    std::int32_t offset;
    float weight;
  };
  std::vector<PlaneTerm> planeTerms;

  mutable std::mutex mutex;
  mutable PaddedLight padded;
  mutable std::vector<float> patches, products;
  mutable std::vector<float> windows;  // Band: per thread, C_l windows of rowWidth floats + C_l sums

  std::size_t bytes() const {
    std::size_t b = band32.size() * 4 + band16.size() * 2 + band8.size() + (rowStep.size() + rowLow.size()) * 4 +
                    (groupStart.size() + groupPixels.size() + cellStart.size() + cellOffsets.size()) * 4 +
                    groupRowStart.size() * 8 + basisT.size() * 4 + atomsT.size() * 4 +
                    planeStart.size() * 4 + planeTerms.size() * sizeof(PlaneTerm) + anchorX.size() * 8;
    for (const auto& r : outside) b += r.weights.size() * 4;
    b += blind.size() * sizeof(std::size_t);
    if (codes) b += codes->bandBytes();
    return b;
  }

  int lightChannel(int Cl, int c, int s) const { return Cl == 1 ? 0 : (S == 1 ? c : s); }

#ifdef VITRAIL_HAVE_F16C
  // Band: adds the rows of anchor entries k0..k1 that read light channel lc to their pixels'
  // outputs, the window (NV·8 floats, zero tail) staying in registers.
  template <int NV, class W>
  void bandAnchor(const W* band, std::size_t stride, const float* window, float windowSum, int Cl, int lc,
                  std::uint32_t k0, std::uint32_t k1, ImageView out) const {
    __m256 win[NV];
    for (int i = 0; i < NV; ++i) win[i] = _mm256_loadu_ps(window + 8 * i);
    const int CS = C * S;
    const std::size_t first = std::size_t(k0) * CS;  // band points at the group's first row
    const auto row = [&](std::size_t r) {
      const W* weights = band + (r - first) * stride;
      // The rows stream from memory in this order: their lines asked for 16 kB ahead (as the
      // plain banded kernel does; 2048² float32 frames 1.3× faster measured on a Zen 4 core).
      for (std::size_t b = 0; b < stride * sizeof(W); b += 64)
        __builtin_prefetch(reinterpret_cast<const char*>(weights) + 16384 + b);
      const float d = dotWindow<NV>(weights, win);
      if constexpr (std::is_same_v<W, std::uint8_t>)
        return rowStep[r] * d + (rowLow.empty() ? 0.f : rowLow[r] * windowSum);
      else
        return d;
    };
    for (std::uint32_t k = k0; k < k1; ++k) {
      float* dst = out.data + std::size_t(groupPixels[k]) * C;  // out.pixel(y, x), p = y W_c + x
      const std::size_t r0 = std::size_t(k) * CS;
      if (S == 1 && Cl == C) {  // per-channel LTM, colour light: one row a pixel reads this channel
        dst[lc] += row(r0 + lc);
      } else if (S == 1) {  // grey light: every row reads it
        for (int c = 0; c < C; ++c) dst[c] += row(r0 + c);
      } else {
        for (int c = 0; c < C; ++c)
          for (int s = 0; s < S; ++s)
            if (lightChannel(Cl, c, s) == lc) dst[c] += row(r0 + std::size_t(c) * S + s);
      }
    }
  }
  // All C_l channels of anchor a (windows: C_l × rowWidth floats, n_a kept cells, zero tail).
  template <int NV>
  void bandAnchorAll(std::size_t a, int n, const float* windows, const float* sums, int Cl, ImageView out) const {
    const std::uint32_t k0 = groupStart[a], k1 = groupStart[a + 1];
    for (std::uint32_t k = k0; k < k1; ++k) std::fill_n(out.data + std::size_t(groupPixels[k]) * C, C, 0.f);
    const std::size_t at = groupRowStart[a];
    for (int lc = 0; lc < Cl; ++lc) {
      const float* win = windows + std::size_t(lc) * rowWidth;
      switch (precision) {
        case RelightPrecision::Float32: bandAnchor<NV>(band32.data() + at, NV * 8, win, 0.f, Cl, lc, k0, k1, out); break;
        case RelightPrecision::Float16: bandAnchor<NV>(band16.data() + at, NV * 8, win, 0.f, Cl, lc, k0, k1, out); break;
        case RelightPrecision::Int8: bandAnchor<NV>(band8.data() + at, std::size_t(n), win, sums[lc], Cl, lc, k0, k1, out); break;
      }
    }
  }
#endif

  void prepareBand(const Ltm& t);
  void prepareBasis(const Ltm& t, double tolerance);
  void preparePlanes(const Ltm& t);
  void estimateCosts(const Ltm& t, int lightChannels, int rankGuess);
  void relightOutside(const PaddedLight& planes, int Cl, ImageView out) const;
};

void PreparedRelighter::Impl::prepareBand(const Ltm& t) {
  // Counting sort of the in-plane pixels by anchor: pixels sharing a window become neighbours.
  const std::int64_t Ml = g.lightPixels();
  const int Wl = g.light().width;
  groupStart.assign(std::size_t(Ml) + 1, 0);
  for (std::size_t p = 0; p < anchorX.size(); ++p)
    if (anchorX[p] != kOutside) ++groupStart[std::size_t(anchorY[p]) * Wl + anchorX[p] + 1];
  for (std::int64_t a = 0; a < Ml; ++a) groupStart[a + 1] += groupStart[a];
  groupPixels.resize(groupStart[Ml]);
  {
    std::vector<std::uint32_t> next(groupStart.begin(), groupStart.end() - 1);
    for (std::size_t p = 0; p < anchorX.size(); ++p)
      if (anchorX[p] != kOutside) groupPixels[next[std::size_t(anchorY[p]) * Wl + anchorX[p]]++] = std::uint32_t(p);
  }

  // A row of entry k, slot cs: decoded, cells off the light plane cleared (structural zeros that
  // meet zero light; clearing them keeps the int8 grid to the weights that count and the row
  // equal to Ltm::band()'s).
  const int CS = C * S;
  const auto decodeRow = [&](std::uint32_t k, int cs, float* row) {
    const std::size_t src = std::size_t(groupPixels[k]) * CS + cs;
    if (t.kind() == LtmKind::Banded)
      std::copy(t.band().data() + src * nu, t.band().data() + (src + 1) * nu, row);
    else
      decodeUnclipped(t, src, row);
    const int ax = anchorX[groupPixels[k]], ay = anchorY[groupPixels[k]];
    for (int i = 0; i < w; ++i)
      for (int j = 0; j < w; ++j) {
        const int u = ax - h + j, v = ay - h + i;
        if (u < 0 || v < 0 || u >= g.light().width || v >= g.light().height) row[i * w + j] = 0.f;
      }
  };
  const int nt = resolveThreads(threads);
  std::vector<std::vector<float>> scratch(static_cast<std::size_t>(nt), std::vector<float>(nu));

  // Pass 1: the cells each group keeps (weighed by one of its rows).
  std::vector<std::uint8_t> keep(std::size_t(Ml) * nu, 0);
  parallelFor(0, Ml, threads, [&](std::int64_t a, int tid) {
    float* row = scratch[std::size_t(tid)].data();
    std::uint8_t* mask = keep.data() + std::size_t(a) * nu;
    for (std::uint32_t k = groupStart[a]; k < groupStart[a + 1]; ++k)
      for (int cs = 0; cs < CS; ++cs) {
        decodeRow(k, cs, row);
        for (int i = 0; i < nu; ++i) mask[i] |= row[i] != 0.f;
      }
  });
  rowWidth = (nu + 7) / 8 * 8;  // the widest group's window
  const int paddedStride = g.light().width + 2 * h;
  cellStart.assign(std::size_t(Ml) + 1, 0);
  groupRowStart.assign(std::size_t(Ml) + 1, 0);
  cellOffsets.clear();
  for (std::int64_t a = 0; a < Ml; ++a) {
    const std::uint8_t* mask = keep.data() + std::size_t(a) * nu;
    for (int i = 0; i < nu; ++i)
      if (mask[i]) cellOffsets.push_back(std::uint32_t((i / w) * paddedStride + i % w));
    cellStart[a + 1] = std::uint32_t(cellOffsets.size());
    const int n = int(cellStart[a + 1] - cellStart[a]);
    const int rowStride = precision == RelightPrecision::Int8 ? n : (n + 7) / 8 * 8;
    groupRowStart[a + 1] = groupRowStart[a] + std::uint64_t(groupStart[a + 1] - groupStart[a]) * CS * rowStride;
  }
  keep = {};

  // Pass 2: the kept cells of every row, float rows padded to whole 8-float vectors (zero tail),
  // int8 rows packed (n_a bytes).
  const std::size_t kept = groupPixels.size() * CS;
  const std::uint64_t total = groupRowStart[Ml];
  switch (precision) {
    case RelightPrecision::Float32: band32.assign(total, 0.f); break;
    case RelightPrecision::Float16: band16.assign(total, 0); break;
    case RelightPrecision::Int8:
      band8.assign(total + rowWidth, 0);
      rowStep.assign(kept, 0.f);
      rowLow.assign(kept, 0.f);
      break;
  }
  parallelFor(0, Ml, threads, [&](std::int64_t a, int tid) {
    float* row = scratch[std::size_t(tid)].data();
    const std::uint32_t c0 = cellStart[a];
    const int n = int(cellStart[a + 1] - c0);
    const int rowStride = precision == RelightPrecision::Int8 ? n : (n + 7) / 8 * 8;
    // Kept cell index in the window, from its padded offset.
    std::vector<int> cells(static_cast<std::size_t>(n));
    for (int e = 0; e < n; ++e) {
      const std::uint32_t off = cellOffsets[c0 + e];
      cells[e] = int(off / paddedStride) * w + int(off % paddedStride);
    }
    for (std::uint32_t k = groupStart[a]; k < groupStart[a + 1]; ++k)
      for (int cs = 0; cs < CS; ++cs) {
        decodeRow(k, cs, row);
        const std::size_t dst = std::size_t(k) * CS + cs;
        const std::size_t at = groupRowStart[a] + (dst - std::size_t(groupStart[a]) * CS) * rowStride;
        if (precision == RelightPrecision::Float32) {
          for (int e = 0; e < n; ++e) band32[at + e] = row[cells[e]];
        } else if (precision == RelightPrecision::Float16) {
          for (int e = 0; e < n; ++e) band16[at + e] = toHalf(row[cells[e]]);
        } else {
          // The row's own grid from min(0, min w) to max(0, max w): zeros stay exact.
          float lo = 0.f, hi = 0.f;
          for (int i = 0; i < nu; ++i) {
            lo = std::min(lo, row[i]);
            hi = std::max(hi, row[i]);
          }
          const float range = hi - lo, inv = range > 0 ? 255.f / range : 0.f;
          for (int e = 0; e < n; ++e)  // round half up
            band8[at + e] = std::uint8_t(std::min(255.f, std::max(0.f, (row[cells[e]] - lo) * inv)) + 0.5f);
          rowStep[dst] = range / 255.f;
          rowLow[dst] = lo;
        }
      }
  });
  if (precision == RelightPrecision::Int8 &&
      std::all_of(rowLow.begin(), rowLow.end(), [](float v) { return v == 0.f; }))
    rowLow = {};
}

void PreparedRelighter::Impl::prepareBasis(const Ltm& t, double tolerance) {
  // Principal directions of the rows, from a sample of at most ~20000 rows.
  const std::int64_t step = std::max<std::int64_t>(1, rows / 20000);
  Eigen::MatrixXd gram = Eigen::MatrixXd::Zero(nu, nu);
  std::vector<float> row(nu);
  Eigen::VectorXd v(nu);
  for (std::int64_t r = 0; r < rows; r += step) {
    if (t.kind() == LtmKind::Banded)
      std::copy(t.band().data() + r * nu, t.band().data() + (r + 1) * nu, row.begin());
    else
      decodeUnclipped(t, std::size_t(r), row.data());
    for (int i = 0; i < nu; ++i) v[i] = row[i];
    gram.selfadjointView<Eigen::Lower>().rankUpdate(v);
  }
  gram = gram.selfadjointView<Eigen::Lower>();
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(gram);
  const Eigen::VectorXd& lambda = eig.eigenvalues();  // ascending
  const double total = std::max(lambda.sum(), 0.0);
  // Smallest r whose discarded energy fraction is within tolerance².
  double tail = total;
  rank = 0;
  while (rank < nu && (total <= 0 || tail > tolerance * tolerance * total)) {
    tail -= std::max(0.0, lambda[nu - 1 - rank]);
    ++rank;
  }
  // Whole 8-float vectors cost the same as a partial one: round up (more accuracy, free).
  const int rounded = std::min(nu, (std::max(rank, 1) + 7) / 8 * 8);
  for (; rank < rounded; ++rank) tail -= std::max(0.0, lambda[nu - 1 - rank]);
  basisError = total > 0 ? std::sqrt(std::max(0.0, tail) / total) : 0.0;
  basisT.assign(std::size_t(nu) * rank, 0.f);
  for (int i = 0; i < nu; ++i)
    for (int k = 0; k < rank; ++k) basisT[std::size_t(i) * rank + k] = float(eig.eigenvectors()(i, nu - 1 - k));
  rowWidth = rank;

  // Coefficients c = V τ per row. Coded rows: from a table of V · (shifted atom), s r a row.
  std::vector<float> coef(std::size_t(rows) * rank, 0.f);
  Eigen::Map<const RowMatrix> Vt(basisT.data(), nu, rank);
  if (t.kind() == LtmKind::Banded) {
    Eigen::Map<const RowMatrix> band(t.band().data(), rows, nu);
    const std::int64_t block = 4096;
    parallelFor(0, (rows + block - 1) / block, threads, [&](std::int64_t b, int) {
      const std::int64_t r0 = b * block, n = std::min(block, rows - r0);
      Eigen::Map<RowMatrix>(coef.data() + r0 * rank, n, rank).noalias() = band.middleRows(r0, n) * Vt;
    });
  } else {
    const AtomSet& atoms = t.atoms();
    const int wdA = atoms.window, oA = t.atomOffset(), side = 2 * oA + 1;
    std::vector<float> table(std::size_t(atoms.count) * side * side * rank, 0.f);
    parallelFor(0, atoms.count, threads, [&](std::int64_t k, int) {
      std::vector<float> shifted(nu);
      for (int dy = -oA; dy <= oA; ++dy)
        for (int dx = -oA; dx <= oA; ++dx) {
          std::fill(shifted.begin(), shifted.end(), 0.f);
          const float* a = atoms.atom(int(k));
          for (int i = 0; i < wdA; ++i)
            for (int j = 0; j < wdA; ++j) shifted[(i + oA + dy) * w + j + oA + dx] = a[i * wdA + j];
          float* dst = table.data() + ((std::size_t(k) * side + dy + oA) * side + dx + oA) * rank;
          Eigen::Map<Eigen::RowVectorXf>(dst, rank).noalias() = Eigen::Map<const Eigen::RowVectorXf>(shifted.data(), nu) * Vt;
        }
    });
    parallelFor(0, rows, threads, [&](std::int64_t r, int) {
      float* c = coef.data() + r * rank;
      for (const CodeTerm* e = t.termsBegin(std::size_t(r)); e != t.termsEnd(std::size_t(r)); ++e) {
        const float* tv = table.data() + ((std::size_t(e->atom) * side + e->dy + oA) * side + e->dx + oA) * rank;
        for (int k = 0; k < rank; ++k) c[k] += e->weight * tv[k];
      }
    });
  }
  if (precision == RelightPrecision::Float16) {
    band16.resize(coef.size());
    for (std::size_t i = 0; i < coef.size(); ++i) band16[i] = toHalf(coef[i]);
  } else {
    band32 = std::move(coef);
  }
}

void PreparedRelighter::Impl::preparePlanes(const Ltm& t) {
  const AtomSet& atoms = t.atoms();
  wd = atoms.window;
  o = t.atomOffset();
  const int nud = wd * wd;
  std::vector<int> remap(atoms.count, -1);
  for (const CodeTerm& e : t.terms()) remap[e.atom] = 0;
  usedAtoms = 0;
  for (int& k : remap)
    if (k == 0) k = usedAtoms++;
  atomsT.assign(std::size_t(nud) * std::max(usedAtoms, 1), 0.f);
  for (int k = 0; k < atoms.count; ++k)
    if (remap[k] >= 0)
      for (int i = 0; i < nud; ++i) atomsT[std::size_t(i) * usedAtoms + remap[k]] = atoms.atom(k)[i];
  const std::size_t nTerms = t.terms().size();
  require(nTerms < std::size_t(std::numeric_limits<std::uint32_t>::max()),
          "PreparedRelighter: planes path holds at most 2^32 terms, the LTM has ", nTerms);
  const int Wa = g.light().width + 2 * o;
  const std::int64_t span = (std::int64_t(2 * o) * Wa + 2 * o) * usedAtoms + usedAtoms;
  require(span < std::numeric_limits<std::int32_t>::max(), "PreparedRelighter: planes path offsets overflow");
  planeStart.resize(std::size_t(rows) + 1);
  planeTerms.resize(nTerms);
  const auto& starts = t.rowStarts();
  for (std::int64_t r = 0; r <= rows; ++r) planeStart[r] = std::uint32_t(starts[r]);
  parallelFor(0, rows, threads, [&](std::int64_t r, int) {
    for (std::uint64_t e = starts[r]; e < starts[r + 1]; ++e) {
      const CodeTerm& term = t.terms()[e];
      planeTerms[e] = {std::int32_t((std::int64_t(o + term.dy) * Wa + (o + term.dx)) * usedAtoms + remap[term.atom]),
                       term.weight};
    }
  });
}

void PreparedRelighter::Impl::estimateCosts(const Ltm& t, int Cl, int rankGuess) {
  // Rough constants of one AVX2 core; only their ratios decide.
  const double T = double(resolveThreads(threads));
  const double dotRate = 6e9 * T, gemmRate = 2e10 * T, gatherRate = 6e8 * T, bandwidth = 1.2e10;
  const double inf = std::numeric_limits<double>::infinity();
  const double R = double(rows), Ml = double(g.lightPixels());
  const double bytesPerWeight = precision == RelightPrecision::Float16 ? 2 : 4;
  // Band: one window gather per anchor (light-sized, cached), then the rows' bytes streamed.
  const double bandRowBytes = precision == RelightPrecision::Int8 ? nu + 4.0 : ((nu + 7) / 8 * 8) * bytesPerWeight;
  costs.band = Cl * Ml * nu * 4 / bandwidth + R * nu / dotRate + R * bandRowBytes / bandwidth;
  const double r = rankGuess;
  costs.basis = Cl * Ml * nu * 8 / bandwidth + Cl * Ml * nu * r / gemmRate + R * r / dotRate +
                R * r * bytesPerWeight / bandwidth;
  if (t.kind() == LtmKind::Coded) {
    const double s = R > 0 ? double(t.terms().size()) / R : 0;
    const int wdA = t.atoms().window, oA = t.atomOffset();
    const double nud = double(wdA) * wdA;
    std::vector<char> used(t.atoms().count, 0);
    for (const CodeTerm& e : t.terms()) used[e.atom] = 1;
    const double Ku = double(std::count(used.begin(), used.end(), 1));
    const double Ma = double(g.light().width + 2 * oA) * (g.light().height + 2 * oA);
    costs.codes = R * s * nud / (dotRate / 3) + R * s * 8 / bandwidth;
    costs.planes = Cl * Ma * nud * 8 / bandwidth + Cl * Ma * nud * Ku / gemmRate + Cl * Ma * Ku * 4 / bandwidth +
                   R * s / gatherRate + R * s * 8 / bandwidth;
  } else {
    costs.codes = costs.band;  // the stored band is read as is
    costs.planes = inf;
  }
}

void PreparedRelighter::Impl::relightOutside(const PaddedLight& planes, int Cl, ImageView out) const {
  const int stride = planes.stride;
  for (const OutsideRows& o2 : outside) {
    float* dst = out.pixel(o2.y, o2.x);
    for (int c = 0; c < C; ++c) {
      float acc = 0.f;
      for (int s = 0; s < S; ++s) {
        const float* plane = planes.plane(lightChannel(Cl, c, s));
        const float* wts = o2.weights.data() + (std::size_t(c) * S + s) * nu;
        for (int i = 0; i < w; ++i)
          for (int j = 0; j < w; ++j) {
            const std::int64_t m = g.lightIndex(o2.a, i, j);
            if (m < 0) continue;
            const int u = int(m % g.light().width), v = int(m / g.light().width);
            acc += wts[i * w + j] * plane[std::size_t(v + h) * stride + u + h];
          }
      }
      dst[c] = acc;
    }
  }
}

PreparedRelighter::PreparedRelighter(const Ltm& ltm, const PreparedRelightOptions& options)
    : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  require(ltm.channels() >= 1, "PreparedRelighter: the LTM is empty");
  require(options.basisTolerance >= 0 && options.basisTolerance < 1 && std::isfinite(options.basisTolerance),
          "PreparedRelighter: basis tolerance must be in [0, 1), got ", options.basisTolerance);
  require(options.lightChannels >= 0, "PreparedRelighter: light channels must be >= 0, got ", options.lightChannels);
  resolveThreads(options.threads);
  m.g = ltm.geometry();
  m.C = ltm.channels();
  m.S = ltm.slots();
  m.nu = m.g.nu();
  m.w = m.g.window();
  m.h = m.g.halfWindow();
  m.rows = m.g.cameraPixels() * m.C * m.S;
  m.precision = options.precision;
  m.threads = options.threads;
  const bool coded = ltm.kind() == LtmKind::Coded;
  require(options.path != RelightPath::Planes || coded,
          "PreparedRelighter: the planes path needs a coded LTM; this one is banded");
  require(options.path != RelightPath::Basis || options.basisTolerance > 0,
          "PreparedRelighter: the basis path is lossy and needs basis_tolerance > 0");
  require(options.path != RelightPath::Basis || options.precision != RelightPrecision::Int8,
          "PreparedRelighter: int8 applies to the band path; the basis path takes float32 or float16");
  const int Cl = options.lightChannels > 0 ? options.lightChannels : m.C;
  m.estimateCosts(ltm, Cl, std::max(1, m.nu / 4));

  m.path = options.path;
  if (m.path == RelightPath::Auto) {
    // Exact paths first; the lossy basis only when allowed, priced with its actual rank.
    RelightPath best = RelightPath::Band;
    for (RelightPath p : {RelightPath::Codes, RelightPath::Planes})
      if (m.costs.of(p) < m.costs.of(best)) best = p;
    if (options.basisTolerance > 0 && options.precision != RelightPrecision::Int8) {
      m.prepareBasis(ltm, options.basisTolerance);
      m.estimateCosts(ltm, Cl, m.rank);
      if (m.costs.basis < m.costs.of(best)) {
        best = RelightPath::Basis;
      } else {
        m.band32.clear();
        m.band16.clear();
        m.basisT.clear();
      }
    }
    m.path = best;
  }
  if (m.path == RelightPath::Codes) {
    m.codes = std::make_shared<const Ltm>(ltm);
    return;
  }

  // Anchors, and the rows of pixels whose window centre is off the plane (affine maps only).
  const Size2 cam = m.g.camera(), lp = m.g.light();
  m.anchorX.resize(std::size_t(cam.area()));
  m.anchorY.resize(std::size_t(cam.area()));
  std::vector<float> row(m.nu);
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x) {
      const Anchor a = m.g.anchor(x, y);
      const std::size_t p = std::size_t(y) * cam.width + x;
      if (a.x >= 0 && a.y >= 0 && a.x < lp.width && a.y < lp.height) {
        m.anchorX[p] = a.x;
        m.anchorY[p] = a.y;
        continue;
      }
      m.anchorX[p] = m.anchorY[p] = kOutside;
      if (!m.g.seesLight(x, y)) {  // every cell off the plane: the pixel is 0
        m.blind.push_back(p);
        continue;
      }
      Impl::OutsideRows o2{x, y, a, std::vector<float>(std::size_t(m.C) * m.S * m.nu, 0.f)};
      for (int c = 0; c < m.C; ++c)
        for (int s = 0; s < m.S; ++s) {
          float* dst = o2.weights.data() + (std::size_t(c) * m.S + s) * m.nu;
          if (coded)
            decodeUnclipped(ltm, ltm.rowIndex(x, y, c, s), dst);
          else
            std::copy(ltm.weights(x, y, c) + s * m.nu, ltm.weights(x, y, c) + (s + 1) * m.nu, dst);
        }
      m.outside.push_back(std::move(o2));
    }

  switch (m.path) {
    case RelightPath::Band: m.prepareBand(ltm); break;
    case RelightPath::Planes: m.preparePlanes(ltm); break;
    case RelightPath::Basis:
      if (m.basisT.empty()) m.prepareBasis(ltm, options.basisTolerance);
      m.estimateCosts(ltm, Cl, m.rank);
      break;
    default: break;
  }
}

PreparedRelighter::~PreparedRelighter() = default;
PreparedRelighter::PreparedRelighter(PreparedRelighter&&) noexcept = default;
PreparedRelighter& PreparedRelighter::operator=(PreparedRelighter&&) noexcept = default;

RelightPath PreparedRelighter::path() const { return impl_->path; }
RelightPrecision PreparedRelighter::precision() const { return impl_->precision; }
std::size_t PreparedRelighter::bytes() const { return impl_->bytes(); }
const RelightCosts& PreparedRelighter::costs() const { return impl_->costs; }
int PreparedRelighter::basisRank() const { return impl_->path == RelightPath::Basis ? impl_->rank : 0; }
double PreparedRelighter::basisError() const { return impl_->path == RelightPath::Basis ? impl_->basisError : 0.0; }
const BandGeometry& PreparedRelighter::geometry() const { return impl_->g; }
int PreparedRelighter::channels() const { return impl_->C; }

std::string PreparedRelighter::describe() const {
  std::ostringstream os;
  os << "PreparedRelighter(path=" << relightPathName(impl_->path)
     << ", precision=" << relightPrecisionName(impl_->precision)
     << ", bytes=" << bytes();
  if (impl_->path == RelightPath::Basis) os << ", rank=" << impl_->rank << ", error=" << impl_->basisError;
  if (impl_->path == RelightPath::Planes) os << ", atoms=" << impl_->usedAtoms;
  os << ", " << impl_->g.describe() << ")";
  return os.str();
}

Image PreparedRelighter::relight(ConstImageView light) const {
  Image out(impl_->g.camera().height, impl_->g.camera().width, impl_->C);
  relight(light, out.view());
  return out;
}

void PreparedRelighter::relight(ConstImageView light, ImageView out) const {
  const Impl& m = *impl_;
  checkLight(m.g, m.C, light, "PreparedRelighter.relight");
  const Size2 cam = m.g.camera(), lp = m.g.light();
  require(out.width == cam.width && out.height == cam.height && out.channels == m.C, "PreparedRelighter.relight: output is ",
          out.width, "x", out.height, "x", out.channels, ", expected ", cam.width, "x", cam.height, "x", m.C);
  if (m.path == RelightPath::Codes) return vitrail::relight(*m.codes, light, out, m.threads);

  std::lock_guard<std::mutex> lock(m.mutex);
  const int Cl = light.channels, C = m.C, S = m.S, w = m.w;
  padLight(light, m.h, m.padded);
  const int stride = m.padded.stride;
  const bool half = m.precision == RelightPrecision::Float16;

  if (m.path == RelightPath::Band) {
    // Anchor by anchor: gather the C_l light windows once (zero tail), then stream the rows of
    // the pixels that share them.
    const int q = m.rowWidth, CS = C * S;
    const std::size_t perThread = std::size_t(Cl) * (q + 1);
    if (m.windows.size() < perThread * resolveThreads(m.threads)) m.windows.assign(perThread * resolveThreads(m.threads), 0.f);
    const bool low = !m.rowLow.empty();
    const int threads = frameThreads(double(m.rows) * q, m.threads);
    parallelFor(0, lp.height, threads, [&](std::int64_t v, int tid) {
      float* win = m.windows.data() + perThread * tid;
      float* sums = win + std::size_t(Cl) * q;
      for (int u = 0; u < lp.width; ++u) {
        const std::size_t a = std::size_t(v) * lp.width + u;
        const std::uint32_t k0 = m.groupStart[a], k1 = m.groupStart[a + 1];
        if (k0 == k1) continue;
        const std::uint32_t* cells = m.cellOffsets.data() + m.cellStart[a];
        const int n = int(m.cellStart[a + 1] - m.cellStart[a]), qa = (n + 7) / 8 * 8, nvec = qa / 8;
        if (n == 0) {
          for (std::uint32_t k = k0; k < k1; ++k) std::fill_n(out.data + std::size_t(m.groupPixels[k]) * C, C, 0.f);
          continue;
        }
        for (int lc = 0; lc < Cl; ++lc) {
          const float* src = m.padded.plane(lc) + std::size_t(v) * stride + u;  // window top-left
          float* dst = win + std::size_t(lc) * q;
          for (int e = 0; e < n; ++e) dst[e] = src[cells[e]];
          for (int e = n; e < qa; ++e) dst[e] = 0.f;
          if (low) {
            float sum = 0.f;
            for (int e = 0; e < n; ++e) sum += dst[e];
            sums[lc] = sum;
          }
        }
#ifdef VITRAIL_HAVE_F16C
        // Windows of up to 96 kept cells stay in registers.
        switch (nvec) {
          case 1: m.bandAnchorAll<1>(a, n, win, sums, Cl, out); continue;
          case 2: m.bandAnchorAll<2>(a, n, win, sums, Cl, out); continue;
          case 3: m.bandAnchorAll<3>(a, n, win, sums, Cl, out); continue;
          case 4: m.bandAnchorAll<4>(a, n, win, sums, Cl, out); continue;
          case 5: m.bandAnchorAll<5>(a, n, win, sums, Cl, out); continue;
          case 6: m.bandAnchorAll<6>(a, n, win, sums, Cl, out); continue;
          case 7: m.bandAnchorAll<7>(a, n, win, sums, Cl, out); continue;
          case 8: m.bandAnchorAll<8>(a, n, win, sums, Cl, out); continue;
          case 9: m.bandAnchorAll<9>(a, n, win, sums, Cl, out); continue;
          case 10: m.bandAnchorAll<10>(a, n, win, sums, Cl, out); continue;
          case 11: m.bandAnchorAll<11>(a, n, win, sums, Cl, out); continue;
          case 12: m.bandAnchorAll<12>(a, n, win, sums, Cl, out); continue;
          default: break;
        }
#endif
        const std::size_t at = m.groupRowStart[a], first = std::size_t(k0) * CS;
        const int rowStride = m.precision == RelightPrecision::Int8 ? n : qa;
        for (std::uint32_t k = k0; k < k1; ++k) {
          float* dst = out.data + std::size_t(m.groupPixels[k]) * C;
          const std::size_t r0 = std::size_t(k) * CS;
          for (int c = 0; c < C; ++c) {
            float acc = 0.f;
            for (int s = 0; s < S; ++s) {
              const int lc = m.lightChannel(Cl, c, s);
              const float* lw = win + std::size_t(lc) * q;
              const std::size_t r = r0 + std::size_t(c) * S + s, e = at + (r - first) * rowStride;
              switch (m.precision) {
                case RelightPrecision::Float32: acc += rowDot(m.band32.data() + e, lw, qa); break;
                case RelightPrecision::Float16: acc += rowDot(m.band16.data() + e, lw, qa); break;
                case RelightPrecision::Int8:
                  acc += m.rowStep[r] * dotCodes(m.band8.data() + e, lw, nvec) + (low ? m.rowLow[r] * sums[lc] : 0.f);
                  break;
              }
            }
            dst[c] = acc;
          }
        }
      }
    });
  } else if (m.path == RelightPath::Basis) {
    // Per light channel: the window matrix (H_l W_l × ν), then B = windows · Vᵀ (H_l W_l × r).
    const std::int64_t Ml = m.g.lightPixels();
    const int r = m.rank;
    m.patches.resize(std::size_t(Ml) * m.nu);
    m.products.resize(std::size_t(Ml) * r * Cl);
    for (int lc = 0; lc < Cl; ++lc) {
      patchMatrix(m.padded.plane(lc), stride, lp.width, lp.height, w, std::size_t(m.nu), m.patches.data(),
                  m.threads);
      gemm(m.patches.data(), m.basisT.data(), m.products.data() + std::size_t(Ml) * r * lc, Ml, m.nu, r, m.threads);
    }
    parallelFor(0, cam.height, m.threads, [&](std::int64_t yy, int) {
      const int y = int(yy);
      for (int x = 0; x < cam.width; ++x) {
        const std::size_t p = std::size_t(y) * cam.width + x;
        if (m.anchorX[p] == kOutside) continue;
        const std::size_t at = std::size_t(m.anchorY[p]) * lp.width + m.anchorX[p];
        float* dst = out.pixel(y, x);
        for (int c = 0; c < C; ++c) {
          float acc = 0.f;
          for (int s = 0; s < S; ++s) {
            const float* b = m.products.data() + (std::size_t(Ml) * m.lightChannel(Cl, c, s) + at) * r;
            const std::size_t row = (p * C + c) * S + s;
            acc += half ? rowDot(m.band16.data() + row * r, b, r) : rowDot(m.band32.data() + row * r, b, r);
          }
          dst[c] = acc;
        }
      }
    });
  } else {  // Planes
    const int Wa = lp.width + 2 * m.o, Ha = lp.height + 2 * m.o, Ku = m.usedAtoms, nud = m.wd * m.wd;
    const std::size_t Ma = std::size_t(Wa) * Ha;
    m.patches.resize(Ma * nud);
    m.products.resize(Ma * Ku * Cl);
    for (int lc = 0; lc < Cl && Ku > 0; ++lc) {
      patchMatrix(m.padded.plane(lc), stride, Wa, Ha, m.wd, std::size_t(nud), m.patches.data(), m.threads);
      gemm(m.patches.data(), m.atomsT.data(), m.products.data() + Ma * Ku * lc, std::int64_t(Ma), nud, Ku, m.threads);
    }
    parallelFor(0, cam.height, m.threads, [&](std::int64_t yy, int) {
      const int y = int(yy);
      for (int x = 0; x < cam.width; ++x) {
        const std::size_t p = std::size_t(y) * cam.width + x;
        if (m.anchorX[p] == kOutside) continue;
        const std::size_t base = (std::size_t(m.anchorY[p]) * Wa + m.anchorX[p]) * Ku;
        float* dst = out.pixel(y, x);
        for (int c = 0; c < C; ++c) {
          float acc = 0.f;
          for (int s = 0; s < S; ++s) {
            const float* A = m.products.data() + Ma * Ku * m.lightChannel(Cl, c, s) + base;
            const std::size_t row = (p * C + c) * S + s;
            for (std::uint32_t e = m.planeStart[row]; e < m.planeStart[row + 1]; ++e)
              acc += m.planeTerms[e].weight * A[m.planeTerms[e].offset];
          }
          dst[c] = acc;
        }
      }
    });
  }
  if (!m.outside.empty()) m.relightOutside(m.padded, Cl, out);
  for (std::size_t p : m.blind) std::fill_n(out.data + p * C, C, 0.f);
}

}  // namespace vitrail
