// SPDX-License-Identifier: Apache-2.0
#include "vitrail/relight/relight.h"

#include <algorithm>
#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

#include "kernels.h"
#include "light_planes.h"
#include "vitrail/model/parallel.h"

namespace vitrail {

namespace {

using detail::PaddedLight;
namespace kernels = relight_kernels;

// A run of a window's cells: `length` cells of window row `row` from column `column` on.
struct CellRun {
  int row, column, length;
};

// One thread's light windows: per light channel and slot, the p × p block the rows read, gathered
// into contiguous floats with a zero tail to whole 16-float vectors (so the SIMD dots, AVX2 or
// AVX-512, read whole vectors) and reused while
// the slot's anchor stays the same. Slots are light columns (an anchor row's windows all kept:
// the camera rows over one light row reuse them, and a window is read long after it was written,
// never stalled on its own stores) or, for shifted atoms, the shifts of the current anchor.
// Given a dictionary's support (`CellRuns`), only those cells are gathered, in the order the
// compacted atoms store them.
class WindowCache {
 public:
  WindowCache(const PaddedLight& planes, int p, int slots)
      : planes_(planes), p_(p), q_((p * p + 15) / 16 * 16), slots_(slots),
        data_(std::size_t(planes.channels) * slots * q_), anchor_(std::size_t(planes.channels) * slots, -1) {}
  // Windows of the cells `runs` names, q floats each (whole vectors, zero tail).
  WindowCache(const PaddedLight& planes, const std::vector<CellRun>& runs, int q, int slots)
      : planes_(planes), p_(0), q_(q), slots_(slots), runs_(runs),
        data_(std::size_t(planes.channels) * slots * q_), anchor_(std::size_t(planes.channels) * slots, -1) {}

  // The window of light channel `lc` in slot `index`, whose top-left is (u0, v0) in padded
  // coordinates; `anchor` identifies the anchor (same anchor and slot, same top-left).
  const float* get(int lc, int index, int u0, int v0, std::int64_t anchor) {
    const std::size_t slot = std::size_t(lc) * slots_ + index;
    float* w = data_.data() + slot * q_;
    if (anchor_[slot] != anchor) {
      fill(planes_.plane(lc) + std::size_t(v0) * planes_.stride + u0, w);
      anchor_[slot] = anchor;
    }
    return w;
  }

 private:
  // Out of line: a window is filled once per anchor and slot, read by every row over it.
  __attribute__((noinline)) void fill(const float* topLeft, float* w) const {
    if (runs_.empty()) {
      kernels::gatherWindow(topLeft, planes_.stride, p_, q_, w);
      return;
    }
    int n = 0;
    for (const CellRun& r : runs_) {
      const float* src = topLeft + std::size_t(r.row) * planes_.stride + r.column;
      for (int j = 0; j < r.length; ++j) w[n + j] = src[j];
      n += r.length;
    }
    for (; n < q_; ++n) w[n] = 0.f;
  }

  const PaddedLight& planes_;
  int p_, q_, slots_;
  std::vector<CellRun> runs_;
  std::vector<float> data_;
  std::vector<std::int64_t> anchor_;
};

// What one thread holds: its windows and a camera row's anchors.
struct RowScratch {
  WindowCache windows;
  std::vector<Anchor> anchors;
};

std::vector<RowScratch> scratchPerThread(const WindowCache& windows, int width, int threads) {
  return std::vector<RowScratch>(std::size_t(resolveThreads(threads)),
                                 RowScratch{windows, std::vector<Anchor>(std::size_t(width))});
}

// A p × p block with top-left (u0, v0) (padded coordinates) partly off the plane (windows whose
// anchor is off the plane: affine maps): cell by cell, off-plane cells skipped.
float clippedDot(const float* weights, const PaddedLight& planes, int lc, int u0, int v0, int p, const BandGeometry& g) {
  const int h = planes.pad, Wl = g.light().width, Hl = g.light().height;
  const float* plane = planes.plane(lc);
  float dot = 0.f;
  for (int i = 0; i < p; ++i)
    for (int j = 0; j < p; ++j) {
      const int u = u0 + j - h, v = v0 + i - h;  // unpadded light coordinates
      if (u < 0 || v < 0 || u >= Wl || v >= Hl) continue;
      dot += weights[i * p + j] * plane[std::size_t(v + h) * planes.stride + u + h];
    }
  return dot;
}

int lightChannel(const PaddedLight& planes, int S, int c, int s) { return planes.channels == 1 ? 0 : (S == 1 ? c : s); }

#ifdef VITRAIL_HAVE_F16C
// One row's Σ_t weight_t (atom_t · window) over its unshifted terms, as (Σ_t weight_t atom_t) ·
// window: the row is decoded into NV vector accumulators (one FMA a vector a term, NV independent
// chains), then dotted with its window once: a term costs NV FMAs, where a dot a term adds a sum
// and a scaling. Atoms come from a copy on their dictionary's support padded to NV whole vectors
// (zero tail, aligned: no masked or line-splitting loads).
template <int NV>
__attribute__((always_inline)) inline float weightedAtomDot(const CodeTerm* e, const CodeTerm* end, const float* window,
                                                            const float* atoms) {
  __m256 d[NV];
#pragma GCC unroll 16
  for (int i = 0; i < NV; ++i) d[i] = _mm256_setzero_ps();
  for (; e != end; ++e) {
    const float* a = atoms + std::size_t(e->atom) * (8 * NV);
    const __m256 wt = _mm256_set1_ps(e->weight);
#pragma GCC unroll 16
    for (int i = 0; i < NV; ++i) d[i] = _mm256_fmadd_ps(_mm256_load_ps(a + 8 * i), wt, d[i]);
  }
  __m256 acc[2] = {_mm256_setzero_ps(), _mm256_setzero_ps()};
#pragma GCC unroll 16
  for (int i = 0; i < NV; ++i) acc[i % 2] = _mm256_fmadd_ps(d[i], _mm256_loadu_ps(window + 8 * i), acc[i % 2]);
  return kernels::hsum(_mm256_add_ps(acc[0], acc[1]));
}
#endif

#ifdef VITRAIL_HAVE_AVX512_KERNELS
// weightedAtomDot in 16-float vectors: NZ = 3 for a 9 × 9 atom whose dictionary leaves its border
// (6 for a whole one) where AVX2 needs 6 (11): half the loads and FMAs.
template <int NZ>
VITRAIL_AVX512_TARGET __attribute__((always_inline)) inline float weightedAtomDot512(const CodeTerm* e, const CodeTerm* end,
                                                                                    const float* window, const float* atoms) {
  __m512 d[NZ];
#pragma GCC unroll 8
  for (int i = 0; i < NZ; ++i) d[i] = _mm512_setzero_ps();
  for (; e != end; ++e) {
    const float* a = atoms + std::size_t(e->atom) * (16 * NZ);
    const __m512 wt = _mm512_set1_ps(e->weight);
#pragma GCC unroll 8
    for (int i = 0; i < NZ; ++i) d[i] = _mm512_fmadd_ps(_mm512_load_ps(a + 16 * i), wt, d[i]);
  }
  __m512 acc[2] = {_mm512_setzero_ps(), _mm512_setzero_ps()};
#pragma GCC unroll 8
  for (int i = 0; i < NZ; ++i) acc[i % 2] = _mm512_fmadd_ps(d[i], _mm512_loadu_ps(window + 16 * i), acc[i % 2]);
  return kernels::hsum512(_mm512_add_ps(acc[0], acc[1]));
}
#endif

// Coded rows (eqs. 8, 11): y = Σ_t weight_t (shifted atom_t · light window), straight from the
// codes; s terms cost s w_d² multiply-adds and no band is ever decoded. One pixel, any shift (the
// general kernel, and pixels whose anchor is off the plane).
void codedPixel(const Ltm& ltm, const PaddedLight& planes, int x, int y, Anchor a, WindowCache& windows, float* dst) {
  const BandGeometry& g = ltm.geometry();
  const AtomSet& atoms = ltm.atoms();
  const int wd = atoms.window, nud = wd * wd, o = ltm.atomOffset(), side = 2 * o + 1, C = ltm.channels();
  const int S = ltm.slots(), Wl = g.light().width, Hl = g.light().height;
  const bool inside = a.x >= 0 && a.y >= 0 && a.x < Wl && a.y < Hl;
  const std::int64_t key = std::int64_t(a.y) * Wl + a.x;
  for (int c = 0; c < C; ++c) {
    float acc = 0.f;
    for (int s = 0; s < S; ++s) {
      const int lc = lightChannel(planes, S, c, s);
      const std::size_t r = ltm.rowIndex(x, y, c, s);
      for (const CodeTerm *e = ltm.termsBegin(r), *end = ltm.termsEnd(r); e != end; ++e) {
        const float* atom = atoms.atom(e->atom);
        const int u0 = a.x + o + e->dx, v0 = a.y + o + e->dy;  // the shifted atom's top-left, padded
        const int slot = o > 0 ? (e->dy + o) * side + e->dx + o : a.x;  // as relight() lays the slots out
        acc += e->weight * (inside ? kernels::dotRow(atom, windows.get(lc, slot, u0, v0, key), nud)
                                   : clippedDot(atom, planes, lc, u0, v0, wd, g));
      }
    }
    dst[c] = acc;
  }
}

// Camera row y of a coded LTM. NV > 0: unshifted atoms whose support fills NV·8 floats at most;
// NV = 0: any shift.
template <int NV>
void codedRow(const Ltm& ltm, const float* padded, const PaddedLight& planes, int y, RowScratch& scratch, ImageView out) {
  const BandGeometry& g = ltm.geometry();
  const int Wc = g.camera().width, Wl = g.light().width, Hl = g.light().height;
  g.anchorRow(y, 0, Wc, scratch.anchors.data());
  const auto inside = [&](Anchor a) { return a.x >= 0 && a.y >= 0 && a.x < Wl && a.y < Hl; };
  int x = 0;
#ifdef VITRAIL_HAVE_F16C
  if constexpr (NV > 0) {
    const int C = ltm.channels(), S = ltm.slots();
    // The camera row's rows are consecutive (pixel, channel, slot): one running index, each row's
    // end its successor's start.
    const CodeTerm* const terms = ltm.terms().data();
    const std::uint64_t* start = ltm.rowStarts().data() + ltm.rowIndex(0, y, 0, 0);
    float* dst = out.pixel(y, 0);
    for (; x < Wc; ++x, dst += C) {
      const Anchor a = scratch.anchors[std::size_t(x)];
      if (!inside(a)) {
        codedPixel(ltm, planes, x, y, a, scratch.windows, dst);
        start += C * S;
        continue;
      }
      const std::int64_t key = std::int64_t(a.y) * Wl + a.x;
      for (int c = 0; c < C; ++c) {
        float acc = 0.f;
        for (int s = 0; s < S; ++s, ++start)
          acc += weightedAtomDot<NV>(terms + start[0], terms + start[1],
                                     scratch.windows.get(lightChannel(planes, S, c, s), a.x, a.x, a.y, key), padded);
        dst[c] = acc;
      }
    }
  }
#endif
  (void)padded;
  for (; x < Wc; ++x) codedPixel(ltm, planes, x, y, scratch.anchors[std::size_t(x)], scratch.windows, out.pixel(y, x));
}

#ifdef VITRAIL_HAVE_AVX512_KERNELS
// codedRow<NV> with the AVX-512 dot. Its own copy of the row loop: GCC refuses to inline a
// target("avx512f") function into a shared template without that target (checked: "target
// specific option mismatch", functors included), and a call per term would cost the gain.
template <int NZ>
VITRAIL_AVX512_TARGET void codedRow512(const Ltm& ltm, const float* padded, const PaddedLight& planes, int y,
                                       RowScratch& scratch, ImageView out) {
  const BandGeometry& g = ltm.geometry();
  const int Wc = g.camera().width, Wl = g.light().width, Hl = g.light().height, C = ltm.channels(), S = ltm.slots();
  g.anchorRow(y, 0, Wc, scratch.anchors.data());
  // The camera row's rows are consecutive (pixel, channel, slot): one running index, each row's
  // end its successor's start.
  const CodeTerm* const terms = ltm.terms().data();
  const std::uint64_t* start = ltm.rowStarts().data() + ltm.rowIndex(0, y, 0, 0);
  float* dst = out.pixel(y, 0);
  for (int x = 0; x < Wc; ++x, dst += C) {
    const Anchor a = scratch.anchors[std::size_t(x)];
    if (!(a.x >= 0 && a.y >= 0 && a.x < Wl && a.y < Hl)) {
      codedPixel(ltm, planes, x, y, a, scratch.windows, dst);
      start += C * S;
      continue;
    }
    const std::int64_t key = std::int64_t(a.y) * Wl + a.x;
    for (int c = 0; c < C; ++c) {
      float acc = 0.f;
      for (int s = 0; s < S; ++s, ++start)
        acc += weightedAtomDot512<NZ>(terms + start[0], terms + start[1],
                                      scratch.windows.get(lightChannel(planes, S, c, s), a.x, a.x, a.y, key), padded);
      dst[c] = acc;
    }
  }
}
#endif

using CodedRowFn = void (*)(const Ltm&, const float*, const PaddedLight&, int, RowScratch&, ImageView);

// The vector the register kernels pad atoms to: 16 floats where AVX-512 runs, 8 otherwise.
int codedVectorFloats() {
#ifdef VITRAIL_HAVE_AVX512_KERNELS
  if (kernels::avx512Usable()) return 16;
#endif
  return 8;
}

// The row kernel that decodes a row in registers, for unshifted atoms whose support fills
// `vectors` vectors of `vectorFloats` (at most 6 AVX-512 or 12 AVX2 ones: a 9 × 9 window whole,
// larger windows when their atoms leave a border); null when none does (the general kernel runs).
CodedRowFn registerRowKernel(int vectors, int vectorFloats) {
#ifdef VITRAIL_HAVE_AVX512_KERNELS
  if (vectorFloats == 16) {
    switch (vectors) {
#define VITRAIL_CODED_ROW_512(NZ) \
  case NZ: return &codedRow512<NZ>;
      VITRAIL_CODED_ROW_512(1) VITRAIL_CODED_ROW_512(2) VITRAIL_CODED_ROW_512(3) VITRAIL_CODED_ROW_512(4)
      VITRAIL_CODED_ROW_512(5) VITRAIL_CODED_ROW_512(6)
#undef VITRAIL_CODED_ROW_512
      default: return nullptr;
    }
  }
#endif
#ifdef VITRAIL_HAVE_F16C
  switch (vectors) {
#define VITRAIL_CODED_ROW(NV) \
  case NV: return &codedRow<NV>;
    VITRAIL_CODED_ROW(1) VITRAIL_CODED_ROW(2) VITRAIL_CODED_ROW(3) VITRAIL_CODED_ROW(4) VITRAIL_CODED_ROW(5)
    VITRAIL_CODED_ROW(6) VITRAIL_CODED_ROW(7) VITRAIL_CODED_ROW(8) VITRAIL_CODED_ROW(9) VITRAIL_CODED_ROW(10)
    VITRAIL_CODED_ROW(11) VITRAIL_CODED_ROW(12)
#undef VITRAIL_CODED_ROW
    default: return nullptr;
  }
#else
  (void)vectors;
  (void)vectorFloats;
  return nullptr;
#endif
}

// How far ahead the banded kernels ask for the band's lines (floats): 16 kB, about 50 rows of a
// 9 × 9 window (4 and 8 kB measured slower on a Zen 4 core, 32 kB no faster).
constexpr int kPrefetchFloats = 4096;

// Banded rows of camera row y: each row's w² weights against its gathered window.
void bandedRow(const Ltm& ltm, const PaddedLight& planes, int y, RowScratch& scratch, ImageView out) {
  const BandGeometry& g = ltm.geometry();
  const int w = g.window(), nu = g.nu(), C = ltm.channels(), S = ltm.slots();
  const int Wc = g.camera().width, Wl = g.light().width, Hl = g.light().height;
  g.anchorRow(y, 0, Wc, scratch.anchors.data());
  // The camera row's rows are consecutive (pixel, channel, slot) in the band.
  const float* row = ltm.weights(0, y, 0);
  float* dst = out.pixel(y, 0);
  for (int x = 0; x < Wc; ++x, dst += C) {
    const Anchor a = scratch.anchors[std::size_t(x)];
    const bool inside = a.x >= 0 && a.y >= 0 && a.x < Wl && a.y < Hl;
    const std::int64_t key = std::int64_t(a.y) * Wl + a.x;
    for (int c = 0; c < C; ++c) {
      float acc = 0.f;
      for (int s = 0; s < S; ++s, row += nu) {
        const int lc = lightChannel(planes, S, c, s);
        // The band streams from memory: its lines asked for ahead (512² frames 1.6× faster than
        // the hardware prefetcher alone on a Zen 4 core; an AVX-512 twin of this loop gained
        // nothing over it).
        for (int i = 0; i < nu; i += 16) __builtin_prefetch(row + kPrefetchFloats + i);
        // Window top-left in padded coordinates: (a.x - h + h, a.y - h + h).
        acc += inside ? kernels::dotRow(row, scratch.windows.get(lc, a.x, a.x, a.y, key), nu)
                      : clippedDot(row, planes, lc, a.x, a.y, w, g);
      }
      dst[c] = acc;
    }
  }
}

// The atoms on their dictionary's support (the window cells some atom weighs, in row-major order:
// learnt atoms often leave a border no atom uses), copied to whole vectors of `vectorFloats`
// (8 or 16) each (zero tail), 64-byte aligned: the coded row kernel's loads are aligned, need no
// mask, and skip the cells every atom leaves at zero; its windows gather the same cells (`runs`).
// Exact: the cells dropped weigh zero in every term. (`paddedAtoms` keeps the copy of the atom
// sets in use.)
class PaddedAtoms {
 public:
  PaddedAtoms(const AtomSet& atoms, int vectorFloats) {
    const int wd = atoms.window, nud = wd * wd;
    std::vector<int> cells;
    for (int i = 0; i < nud; ++i)
      for (int k = 0; k < atoms.count; ++k)
        if (atoms.atom(k)[i] != 0.f) {
          cells.push_back(i);
          break;
        }
    if (cells.empty()) cells.push_back(0);  // an all-zero dictionary: one cell, weighed zero
    for (std::size_t e = 0; e < cells.size(); ++e) {
      const int row = cells[e] / wd, column = cells[e] % wd;
      if (!runs_.empty() && runs_.back().row == row && runs_.back().column + runs_.back().length == column)
        ++runs_.back().length;
      else
        runs_.push_back({row, column, 1});
    }
    stride_ = (int(cells.size()) + vectorFloats - 1) / vectorFloats * vectorFloats;
    data_.assign(std::size_t(atoms.count) * stride_ + 16, 0.f);
    float* base = data();
    for (int k = 0; k < atoms.count; ++k)
      for (std::size_t e = 0; e < cells.size(); ++e) base[std::size_t(k) * stride_ + e] = atoms.atom(k)[cells[e]];
  }
  const float* data() const { return alignedStart(data_.data()); }
  float* data() { return alignedStart(data_.data()); }
  int stride() const { return stride_; }                         // floats an atom (whole vectors)
  const std::vector<CellRun>& runs() const { return runs_; }     // the support, as window-row runs

 private:
  template <class T>
  static T* alignedStart(T* p) {
    return reinterpret_cast<T*>((reinterpret_cast<std::uintptr_t>(p) + 63) & ~std::uintptr_t(63));
  }
  int stride_ = 0;
  std::vector<CellRun> runs_;
  std::vector<float> data_;
};

// The padded copy of an LTM's atoms, made once per atom set and vector width rather than once a
// frame (a K = 1024 set is 0.4 MB: ~5 µs of a 32² frame's 27 at K = 256). Atom sets are immutable
// and shared (std::shared_ptr<const AtomSet>), so a copy stays valid while its set lives; entries
// are found by owner (never by address, which a new set may reuse) and the few most recent kept.
std::shared_ptr<const PaddedAtoms> paddedAtoms(const std::shared_ptr<const AtomSet>& atoms, int vectorFloats) {
  struct Entry {
    std::weak_ptr<const AtomSet> set;
    int vectorFloats;
    std::shared_ptr<const PaddedAtoms> padded;
  };
  constexpr std::size_t kKept = 4;
  static std::mutex mutex;
  static std::vector<Entry> recent;  // most recent first
  std::lock_guard<std::mutex> lock(mutex);
  recent.erase(std::remove_if(recent.begin(), recent.end(), [](const Entry& e) { return e.set.expired(); }),
               recent.end());
  for (std::size_t i = 0; i < recent.size(); ++i) {
    const Entry& e = recent[i];
    if (e.vectorFloats == vectorFloats && !e.set.owner_before(atoms) && !atoms.owner_before(e.set)) {
      std::rotate(recent.begin(), recent.begin() + std::ptrdiff_t(i), recent.begin() + std::ptrdiff_t(i) + 1);
      return recent.front().padded;
    }
  }
  auto padded = std::make_shared<const PaddedAtoms>(*atoms, vectorFloats);
  recent.insert(recent.begin(), Entry{atoms, vectorFloats, padded});
  if (recent.size() > kKept) recent.pop_back();
  return padded;
}

// Camera rows in blocks of 8 a task: the rows over one light row run on one thread and reuse its windows.
template <class Body>
void forRowBlocks(const BandGeometry& g, int threads, const Body& body) {
  constexpr int kRows = 8;
  const int H = g.camera().height;
  parallelFor(0, (H + kRows - 1) / kRows, threads, [&](std::int64_t b, int tid) {
    for (int y = int(b) * kRows, end = std::min(H, y + kRows); y < end; ++y) body(y, tid);
  });
}

}  // namespace

void relight(const Ltm& ltm, ConstImageView light, ImageView out, int threads) {
  detail::checkLight(ltm.geometry(), ltm.channels(), light, "relight");
  const BandGeometry& g = ltm.geometry();
  require(out.width == g.camera().width && out.height == g.camera().height && out.channels == ltm.channels(),
          "relight: output is ", out.width, "x", out.height, "x", out.channels, ", expected ", g.camera().width,
          "x", g.camera().height, "x", ltm.channels());
  // Light padded by the half window: every window of an anchor on the plane is a plain block.
  PaddedLight planes;
  detail::padLight(light, g.halfWindow(), planes);
  const int Wc = g.camera().width;
  if (ltm.kind() == LtmKind::Coded) {
    const int o = ltm.atomOffset();
    // Window slots: light columns for unshifted atoms, the shifts of the current anchor otherwise.
    const int slots = o > 0 ? (2 * o + 1) * (2 * o + 1) : g.light().width;
    if (o == 0) {
      const int vectorFloats = codedVectorFloats();
      const std::shared_ptr<const PaddedAtoms> padded = paddedAtoms(ltm.atomSet(), vectorFloats);
      if (const CodedRowFn row = registerRowKernel(padded->stride() / vectorFloats, vectorFloats)) {
        // Threads by the work in streamed-band multiply-adds (what frameThreads' floor is in): a
        // register kernel's runs about 4× faster (measured on a Zen 4 core: 12 ns a row of 6 terms
        // of 48 floats, 13 ns a banded row of 81), and a second thread's wake-up costs more than
        // it saves below ~100 µs of work (a 64² frame: 0.05 ms on one thread, 0.08 median on two).
        threads = detail::frameThreads(double(ltm.terms().size()) * padded->stride() / 4, threads);
        std::vector<RowScratch> scratch =
            scratchPerThread(WindowCache(planes, padded->runs(), padded->stride(), slots), Wc, threads);
        const float* atoms = padded->data();
        forRowBlocks(g, threads, [&](int y, int tid) { row(ltm, atoms, planes, y, scratch[std::size_t(tid)], out); });
        return;
      }
    }
    threads = detail::frameThreads(double(ltm.terms().size()) * ltm.atoms().window * ltm.atoms().window, threads);
    std::vector<RowScratch> scratch = scratchPerThread(WindowCache(planes, ltm.atoms().window, slots), Wc, threads);
    forRowBlocks(g, threads,
                 [&](int y, int tid) { codedRow<0>(ltm, nullptr, planes, y, scratch[std::size_t(tid)], out); });
    return;
  }
  threads = detail::frameThreads(double(g.cameraPixels()) * ltm.channels() * g.nu(), threads);
  std::vector<RowScratch> scratch = scratchPerThread(WindowCache(planes, g.window(), g.light().width), Wc, threads);
  forRowBlocks(g, threads, [&](int y, int tid) { bandedRow(ltm, planes, y, scratch[std::size_t(tid)], out); });
}

Image relight(const Ltm& ltm, ConstImageView light, int threads) {
  Image out(ltm.geometry().camera().height, ltm.geometry().camera().width, ltm.channels());
  relight(ltm, light, out.view(), threads);
  return out;
}

ImageStack relightStack(const Ltm& ltm, ConstStackView lights, int threads) {
  const BandGeometry& g = ltm.geometry();
  ImageStack out(lights.count, g.camera().height, g.camera().width, ltm.channels());
  for (int p = 0; p < lights.count; ++p) {
    ImageView dst{out.data() + std::size_t(p) * out.view().frameStride(), g.camera().height, g.camera().width,
                  ltm.channels()};
    relight(ltm, lights.frame(p), dst, threads);
  }
  return out;
}

}  // namespace vitrail
