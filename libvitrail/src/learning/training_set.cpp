// SPDX-License-Identifier: Apache-2.0
#include "vitrail/learning/training_set.h"

#include <cmath>
#include <cstring>
#include <limits>

#include "random.h"
#include "vitrail/model/parallel.h"

namespace vitrail {

namespace {

// Flood-fill workspace for one w × w window (reused across LTFs by a thread).
struct ComponentWork {
  std::vector<int> label, stack;
  void size(int nu) {
    if (int(label.size()) != nu) label.assign(nu, 0), stack.assign(nu, 0);
  }
};

Component largest(const float* ltf, int w, double threshold, Connectivity conn, ComponentWork& ws, int* bestLabel) {
  const int nu = w * w;
  ws.size(nu);
  float peak = 0.f;
  for (int m = 0; m < nu; ++m) peak = std::max(peak, ltf[m]);
  std::fill(ws.label.begin(), ws.label.end(), 0);
  Component best;
  *bestLabel = 0;
  if (!(peak > 0.f) || !std::isfinite(peak)) return best;
  const float cut = float(threshold * peak);
  // Foreground: positive and ≥ threshold × peak (negative weights of unconstrained fits are background).
  auto fg = [&](int m) { return ltf[m] > 0.f && ltf[m] >= cut; };
  int next = 0;
  for (int seed = 0; seed < nu; ++seed) {
    if (ws.label[seed] || !fg(seed)) continue;
    const int id = ++next;
    Component c;
    c.rowMin = c.colMin = w;
    c.rowMax = c.colMax = -1;
    int top = 0;
    ws.stack[top++] = seed;
    ws.label[seed] = id;
    while (top) {
      const int m = ws.stack[--top];
      const int i = m / w, j = m % w;
      ++c.cells;
      c.mass += ltf[m];
      c.rowMin = std::min(c.rowMin, i), c.rowMax = std::max(c.rowMax, i);
      c.colMin = std::min(c.colMin, j), c.colMax = std::max(c.colMax, j);
      for (int di = -1; di <= 1; ++di)
        for (int dj = -1; dj <= 1; ++dj) {
          if ((di == 0 && dj == 0) || (conn == Connectivity::Four && di != 0 && dj != 0)) continue;
          const int ii = i + di, jj = j + dj;
          if (ii < 0 || jj < 0 || ii >= w || jj >= w) continue;
          const int n = ii * w + jj;
          if (ws.label[n] || !fg(n)) continue;
          ws.label[n] = id;
          ws.stack[top++] = n;
        }
    }
    if (c.cells > best.cells || (c.cells == best.cells && c.mass > best.mass)) best = c, *bestLabel = id;
  }
  return best;
}

void extract(const float* ltf, int nu, const ComponentWork& ws, int id, float* out) {
  for (int m = 0; m < nu; ++m) out[m] = ws.label[m] == id ? ltf[m] : 0.f;
}

void normaliseL2(float* v, int n) {
  double s = 0;
  for (int m = 0; m < n; ++m) s += double(v[m]) * v[m];
  if (!(s > 0)) return;
  const double inv = 1.0 / std::sqrt(s);
  for (int m = 0; m < n; ++m) v[m] = float(v[m] * inv);
}

// The LTFs of a list of LTMs, indexed globally: LTM l's band holds LTF (y, x, c, s) at
// ((y W + x) C + c) S + s, i.e. its local index times ν.
struct LtfIndex {
  std::vector<const Ltm*> ltms;
  std::vector<std::int64_t> offsets;  // offsets[l] = first global index of LTM l
  int w = 0, nu = 0;

  std::int64_t total() const { return offsets.back(); }
  int source(std::int64_t g) const {
    return int(std::upper_bound(offsets.begin(), offsets.end(), g) - offsets.begin()) - 1;
  }
  const float* ltf(int l, std::int64_t local) const { return ltms[l]->band().data() + std::size_t(local) * nu; }
  // Light-plane position of window cell (0, 0) of this LTF.
  Anchor corner(int l, std::int64_t local) const {
    const Ltm& t = *ltms[l];
    const std::int64_t pixel = local / (std::int64_t(t.channels()) * t.slots());
    const int W = t.geometry().camera().width;
    const Anchor a = t.geometry().anchor(int(pixel % W), int(pixel / W));
    return {a.x - t.geometry().halfWindow(), a.y - t.geometry().halfWindow()};
  }
};

struct LtfInfo {
  std::uint8_t state = 0;  // 0 empty, 1 border, 2 kept
  std::uint8_t r0 = 0, r1 = 0, c0 = 0, c1 = 0;
};

// The translations of a kept component that lose no mass: dy ∈ [dyLo, dyHi], dx ∈ [dxLo, dxHi].
struct Shifts {
  int dyLo, dyHi, dxLo, dxHi;
  Shifts(const LtfInfo& f, int w, int d)
      : dyLo(std::max(-d, -int(f.r0))), dyHi(std::min(d, w - 1 - int(f.r1))),
        dxLo(std::max(-d, -int(f.c0))), dxHi(std::min(d, w - 1 - int(f.c1))) {}
  int nx() const { return dxHi - dxLo + 1; }
  int count() const { return (dyHi - dyLo + 1) * nx(); }
};

constexpr std::int64_t kChunk = 2048;

// v: the smallest extent that covers `fraction` of the `count` components (histogram by extent).
int quantileExtent(const std::vector<std::int64_t>& histogram, std::int64_t count, double fraction) {
  if (count <= 0) return 0;
  const std::int64_t want = std::max<std::int64_t>(1, std::int64_t(std::ceil(fraction * double(count))));
  std::int64_t acc = 0;
  for (std::size_t e = 1; e < histogram.size(); ++e)
    if ((acc += histogram[e]) >= want) return int(e);
  return int(histogram.size()) - 1;
}

// m of the indices [0, N), uniformly without replacement, in increasing order (Knuth's selection
// sampling, Algorithm S: one pass, no index table).
std::vector<std::int64_t> selectSorted(std::int64_t N, std::int64_t m, std::uint64_t seed) {
  std::vector<std::int64_t> selected;
  selected.reserve(std::size_t(std::min(N, m)));
  SplitMix64 rng(seed);
  std::int64_t need = m;
  for (std::int64_t i = 0; i < N && need > 0; ++i)
    if (double(N - i) * rng.uniform() < double(need)) selected.push_back(i), --need;
  return selected;
}

}  // namespace

Component largestComponent(const float* ltf, int window, double threshold, Connectivity connectivity, float* out) {
  require(window > 0, "largestComponent: window must be positive, got ", window);
  require(threshold >= 0 && threshold < 1, "largestComponent: threshold must be in [0, 1), got ", threshold);
  ComponentWork ws;
  int id = 0;
  std::vector<float> copy(ltf, ltf + std::size_t(window) * window);  // out may alias ltf
  const Component c = largest(copy.data(), window, threshold, connectivity, ws, &id);
  extract(copy.data(), window * window, ws, id, out);
  return c;
}

void translateLtf(const float* in, int window, int dy, int dx, float* out) {
  const int w = window;
  for (int i = 0; i < w; ++i)
    for (int j = 0; j < w; ++j) {
      const int si = i - dy, sj = j - dx;
      out[i * w + j] = (si >= 0 && sj >= 0 && si < w && sj < w) ? in[si * w + sj] : 0.f;
    }
}

TrainingSet buildTrainingSet(const std::vector<const Ltm*>& ltms, const TrainingSetOptions& opt) {
  require(!ltms.empty(), "training set: no LTM given");
  require(opt.threshold >= 0 && opt.threshold < 1, "training set: threshold must be in [0, 1), got ", opt.threshold);
  require(opt.shift >= 0, "training set: shift must be >= 0, got ", opt.shift);
  require(opt.emptyThreshold >= 0 && opt.emptyThreshold < 1, "training set: empty threshold must be in [0, 1), got ",
          opt.emptyThreshold);
  require(opt.supportPercentile > 0 && opt.supportPercentile <= 1,
          "training set: support percentile must be in (0, 1], got ", opt.supportPercentile);
  require(opt.maxSize >= 0, "training set: max size must be >= 0 (0 = all), got ", opt.maxSize);
  LtfIndex idx;
  idx.w = ltms[0] ? ltms[0]->geometry().window() : 0;
  idx.nu = idx.w * idx.w;
  idx.offsets.push_back(0);
  for (std::size_t l = 0; l < ltms.size(); ++l) {
    require(ltms[l] != nullptr && !ltms[l]->band().empty(), "training set: LTM ", l, " is empty");
    require(ltms[l]->geometry().window() == idx.w, "training set: all LTMs must share one window; LTM ", l,
            " has window ", ltms[l]->geometry().window(), ", LTM 0 has ", idx.w);
    idx.ltms.push_back(ltms[l]);
    idx.offsets.push_back(idx.offsets.back() + std::int64_t(ltms[l]->band().size() / std::size_t(idx.nu)));
  }
  require(opt.shift < idx.w, "training set: shift ", opt.shift, " must be smaller than the window ", idx.w);
  const int w = idx.w, nu = idx.nu;
  const std::int64_t n = idx.total();
  const std::int64_t chunks = (n + kChunk - 1) / kChunk;
  const int threads = resolveThreads(opt.threads);

  // Pass 0: the largest peak, the reference of "near zero".
  std::vector<float> chunkPeak(chunks, 0.f);
  parallelFor(0, chunks, threads, [&](std::int64_t ch, int) {
    float p = 0.f;
    for (std::int64_t g = ch * kChunk, e = std::min(n, g + kChunk); g < e; ++g) {
      const int l = idx.source(g);
      const float* f = idx.ltf(l, g - idx.offsets[l]);
      for (int m = 0; m < nu; ++m)
        if (std::isfinite(f[m])) p = std::max(p, f[m]);
    }
    chunkPeak[ch] = p;
  });
  float globalPeak = 0.f;
  for (float p : chunkPeak) globalPeak = std::max(globalPeak, p);
  const float emptyBelow = float(opt.emptyThreshold * globalPeak);

  // Pass 1: segment every LTF, keep boxes only (components are recomputed in pass 2, cheaply).
  std::vector<LtfInfo> info(n);
  std::vector<ComponentWork> work(threads);
  parallelFor(0, chunks, threads, [&](std::int64_t ch, int t) {
    for (std::int64_t g = ch * kChunk, e = std::min(n, g + kChunk); g < e; ++g) {
      const int l = idx.source(g);
      const std::int64_t local = g - idx.offsets[l];
      const float* f = idx.ltf(l, local);
      float peak = 0.f;
      bool finite = true;
      for (int m = 0; m < nu; ++m) {
        finite &= std::isfinite(f[m]);
        peak = std::max(peak, f[m]);
      }
      LtfInfo& out = info[g];
      if (!finite || !(peak > emptyBelow) || !(peak > 0.f)) continue;  // state 0: empty
      int id = 0;
      const Component c = largest(f, w, opt.threshold, opt.connectivity, work[t], &id);
      out.r0 = std::uint8_t(c.rowMin), out.r1 = std::uint8_t(c.rowMax);
      out.c0 = std::uint8_t(c.colMin), out.c1 = std::uint8_t(c.colMax);
      out.state = 2;
      if (!opt.keepBorder) {
        const Anchor o = idx.corner(l, local);
        const Size2 light = idx.ltms[l]->geometry().light();
        if (o.x + c.colMin <= 0 || o.y + c.rowMin <= 0 || o.x + c.colMax >= light.width - 1 ||
            o.y + c.rowMax >= light.height - 1)
          out.state = 1;
      }
    }
  });

  TrainingSet set;
  set.window = w;
  set.shift = opt.shift;
  set.threshold = opt.threshold;
  set.connectivity = opt.connectivity;
  set.ltfs = n;
  std::vector<std::int64_t> prefix(n + 1, 0);
  std::vector<std::int64_t> extents(w + 1, 0);
  for (std::int64_t g = 0; g < n; ++g) {
    const LtfInfo& f = info[g];
    std::int64_t count = 0;
    if (f.state == 0) ++set.skippedEmpty;
    else if (f.state == 1) ++set.skippedBorder;
    else {
      ++set.kept;
      ++extents[std::max(f.r1 - f.r0, f.c1 - f.c0) + 1];
      count = Shifts(f, w, opt.shift).count();
    }
    prefix[g + 1] = prefix[g] + count;
  }
  set.pooled = prefix[n];
  set.support = quantileExtent(extents, set.kept, opt.supportPercentile);

  // Uniform subsample without replacement (Knuth's selection sampling: sorted, O(pooled)).
  const std::int64_t N = set.pooled;
  const bool subsample = opt.maxSize > 0 && opt.maxSize < N;
  std::vector<std::int64_t> selected;
  if (subsample) selected = selectSorted(N, opt.maxSize, opt.seed);
  const std::int64_t rows = subsample ? std::int64_t(selected.size()) : N;
  set.samples.assign(std::size_t(rows) * nu, 0.f);

  // Pass 2: write the selected translations of each component, normalised.
  parallelFor(0, chunks, threads, [&](std::int64_t ch, int t) {
    std::vector<float> comp(nu);
    for (std::int64_t g = ch * kChunk, e = std::min(n, g + kChunk); g < e; ++g) {
      if (info[g].state != 2) continue;
      std::int64_t r0 = prefix[g], r1 = prefix[g + 1];
      if (subsample) {
        r0 = std::lower_bound(selected.begin(), selected.end(), prefix[g]) - selected.begin();
        r1 = std::lower_bound(selected.begin(), selected.end(), prefix[g + 1]) - selected.begin();
      }
      if (r0 == r1) continue;
      const int l = idx.source(g);
      const float* f = idx.ltf(l, g - idx.offsets[l]);
      int id = 0;
      largest(f, w, opt.threshold, opt.connectivity, work[t], &id);
      extract(f, nu, work[t], id, comp.data());
      const Shifts sh(info[g], w, opt.shift);
      for (std::int64_t r = r0; r < r1; ++r) {
        const std::int64_t k = (subsample ? selected[r] : r) - prefix[g];  // which translation
        const int dy = sh.dyLo + int(k / sh.nx()), dx = sh.dxLo + int(k % sh.nx());
        float* out = set.samples.data() + std::size_t(r) * nu;
        translateLtf(comp.data(), w, dy, dx, out);
        normaliseL2(out, nu);
      }
    }
  });
  return set;
}

TrainingSet subsampleTrainingSet(const TrainingSet& set, std::int64_t maxSize, std::uint64_t seed) {
  require(maxSize >= 0, "training set: max size must be >= 0 (0 = all), got ", maxSize);
  if (maxSize == 0 || set.size() <= maxSize) return set;
  TrainingSet out = set;
  out.samples.clear();
  out.samples.reserve(std::size_t(maxSize) * set.nu());
  for (std::int64_t i : selectSorted(set.size(), maxSize, seed))
    out.samples.insert(out.samples.end(), set.sample(i), set.sample(i) + set.nu());
  return out;
}

TrainingSet trainingSetFromSamples(int window, const float* samples, std::int64_t count) {
  require(window > 0 && window % 2 == 1, "training set: window must be a positive odd number, got ", window);
  require(count >= 0, "training set: negative sample count ", count);
  const int nu = window * window;
  TrainingSet set;
  set.window = window;
  set.samples.reserve(std::size_t(count) * nu);
  for (std::int64_t i = 0; i < count; ++i) {
    const float* s = samples + std::size_t(i) * nu;
    double ss = 0;
    for (int m = 0; m < nu; ++m) {
      require(std::isfinite(s[m]) && s[m] >= 0.f, "training set: sample ", i, " has a negative or non-finite weight (",
              s[m], ") at cell ", m);
      ss += double(s[m]) * s[m];
    }
    if (!(ss > 0)) continue;
    set.samples.insert(set.samples.end(), s, s + nu);
    normaliseL2(set.samples.data() + set.samples.size() - nu, nu);
  }
  set.ltfs = count;
  set.kept = set.pooled = set.size();
  set.skippedEmpty = count - set.kept;
  // Support of vectors pooled elsewhere: the extents of their non-zero cells' boxes.
  std::vector<std::int64_t> extents(window + 1, 0);
  for (std::int64_t i = 0; i < set.size(); ++i) {
    int r0 = window, r1 = -1, c0 = window, c1 = -1;
    for (int m = 0; m < nu; ++m)
      if (set.sample(i)[m] > 0.f) {
        r0 = std::min(r0, m / window), r1 = std::max(r1, m / window);
        c0 = std::min(c0, m % window), c1 = std::max(c1, m % window);
      }
    ++extents[std::max(r1 - r0, c1 - c0) + 1];
  }
  set.support = quantileExtent(extents, set.size(), TrainingSetOptions{}.supportPercentile);
  return set;
}

}  // namespace vitrail
