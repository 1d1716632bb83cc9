// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/code_pruning.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <mutex>

#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/windows.h"
#include "vitrail/solvers/l1ball.h"
#include "vitrail/solvers/nnls.h"

namespace vitrail {

float roundMantissa(float value, int bits) {
  require(bits >= 0 && bits <= 23, "round_mantissa: bits must be in [0, 23], got ", bits);
  if (bits == 23 || !std::isfinite(value) || value == 0.f) return value;
  std::uint32_t u;
  std::memcpy(&u, &value, sizeof u);
  const int drop = 23 - bits;
  // Round half up on the magnitude; a carry into the exponent is the correct rounding.
  u = ((u + (std::uint32_t(1) << (drop - 1))) >> drop) << drop;
  float out;
  std::memcpy(&out, &u, sizeof out);
  return std::isfinite(out) ? out : value;
}

namespace {

// `value` with its low mantissa bits cleared: never larger than `value`.
float truncateMantissa(float value, int bits) {
  if (bits >= 23 || !std::isfinite(value) || value == 0.f) return value;
  std::uint32_t u;
  std::memcpy(&u, &value, sizeof u);
  u &= ~((std::uint32_t(1) << (23 - bits)) - 1);
  float out;
  std::memcpy(&out, &u, sizeof out);
  return out;
}

constexpr double kInf = std::numeric_limits<double>::infinity();

void checkCoded(const Ltm& ltm, const char* who) {
  require(ltm.kind() == LtmKind::Coded, who, ": the LTM is banded; only coded LTMs have terms to prune");
}

void checkBits(int bits, const char* who) {
  require(bits >= 0 && bits <= 23, who, ": weight_bits must be in [0, 23] (float32 mantissa bits), got ", bits);
}

// One (pixel, channel) problem: its terms over all slots, refit and eliminated together.
struct RowFit {
  Eigen::MatrixXd Bt;           // P × terms: column e is term e's design row (contiguous per term)
  Eigen::MatrixXd Q;            // B Bᵀ
  Eigen::VectorXd q;            // B y
  double yy = 0;                // yᵀy
  std::vector<int> slot;        // slot of each term
  std::vector<double> h;        // on-plane mass of each shifted atom (uniform light's response)
  std::vector<double> cap;      // per slot l1 cap
  bool capped = false;
  NnlsSolver nnls;
  L1BallSolver l1;
  Eigen::MatrixXd sub, pad;
  Eigen::VectorXd qsub, qpad, x, xpad, muv;

  // Fits the terms in `set` (indices into the row's terms); returns their weights in `w`
  // (same order) and the RSS.
  double fit(const std::vector<int>& set, Eigen::VectorXd& w) {
    const int n = int(set.size());
    w.setZero(n);
    if (n == 0) return yy;
    if (!capped) {
      sub.resize(n, n);
      qsub.resize(n);
      for (int a = 0; a < n; ++a) {
        qsub[a] = q[set[a]];
        for (int b = 0; b < n; ++b) sub(a, b) = Q(set[a], set[b]);
      }
      nnls.compute(sub);
      x.setZero(n);
      nnls.solve(qsub, x, false);
      w = x;
    } else {
      // The l1-ball solver takes equal blocks, one per slot: pad each slot's block with
      // zero variables (zero Gram rows: they never join, as their gradient is 0).
      const int S = int(cap.size());
      std::vector<int> count(S, 0);
      for (int a = 0; a < n; ++a) ++count[slot[set[a]]];
      const int m = std::max(1, *std::max_element(count.begin(), count.end()));
      std::vector<int> pos(n);
      std::fill(count.begin(), count.end(), 0);
      for (int a = 0; a < n; ++a) {
        const int s = slot[set[a]];
        pos[a] = s * m + count[s]++;
      }
      pad.setZero(S * m, S * m);
      qpad.setZero(S * m);
      for (int a = 0; a < n; ++a) {
        qpad[pos[a]] = q[set[a]];
        for (int b = 0; b < n; ++b) pad(pos[a], pos[b]) = Q(set[a], set[b]);
      }
      muv.resize(S);
      for (int s = 0; s < S; ++s) muv[s] = cap[s];
      l1.compute(pad, S);
      xpad.setZero(S * m);
      l1.solve(qpad, muv, xpad, false);
      for (int a = 0; a < n; ++a) w[a] = std::max(0.0, xpad[pos[a]]);
    }
    return residual(set, w);
  }

  double residual(const std::vector<int>& set, const Eigen::VectorXd& w) const {
    double r = yy;
    for (std::size_t a = 0; a < set.size(); ++a) {
      r -= 2 * q[set[a]] * w[a];
      for (std::size_t b = 0; b < set.size(); ++b) r += w[a] * Q(set[a], set[b]) * w[b];
    }
    return std::max(0.0, r);
  }
};

// Keeps the entries of `set` whose weight is positive.
void dropZeros(std::vector<int>& set, Eigen::VectorXd& w) {
  std::size_t k = 0;
  for (std::size_t a = 0; a < set.size(); ++a)
    if (w[a] > 0) {
      set[k] = set[a];
      w[k] = w[a];
      ++k;
    }
  set.resize(k);
  w.conservativeResize(std::int64_t(k));
}

// Inverse of Q_FF for the terms in `set`. A tiny ridge keeps near-duplicate atoms
// factorisable; the inverse only ranks candidates and proposes refits, which are checked.
void inverseOf(const RowFit& f, const std::vector<int>& set, Eigen::MatrixXd& inv) {
  const int n = int(set.size());
  Eigen::MatrixXd sub(n, n);
  double trace = 0;
  for (int a = 0; a < n; ++a) {
    for (int b = 0; b < n; ++b) sub(a, b) = f.Q(set[a], set[b]);
    trace += sub(a, a);
  }
  sub.diagonal().array() += 1e-12 * trace / std::max(1, n) + std::numeric_limits<double>::min();
  Eigen::LLT<Eigen::MatrixXd> llt(sub);
  if (llt.info() == Eigen::Success) inv = llt.solve(Eigen::MatrixXd::Identity(n, n));
  else inv = sub.diagonal().cwiseInverse().asDiagonal();
}

// Removes index j from the inverse of a symmetric matrix (Schur complement: O(n²)).
void removeFromInverse(Eigen::MatrixXd& inv, int j) {
  const int n = int(inv.rows());
  const double d = inv(j, j);
  Eigen::VectorXd col = inv.col(j);
  inv -= col * (col.transpose() / d);
  // Delete row and column j.
  for (int a = j; a + 1 < n; ++a) inv.row(a) = inv.row(a + 1);
  for (int a = j; a + 1 < n; ++a) inv.col(a) = inv.col(a + 1);
  inv.conservativeResize(n - 1, n - 1);
}

// Automatic weight precision (weightBits < 0): the fewest mantissa bits in [kAutoBitsMin,
// kAutoBitsMax] whose rounding the row's data cannot see. At most 10 bits, so that every
// rounded weight is a half float and the file stores it in 2 bytes.
constexpr int kAutoBitsMin = 3, kAutoBitsMax = 10;
// "Cannot see": the RSS rises by at most kRoundingRss σ̂² (what one noise draw moves it by, which
// no F-test could tell) and no slot's mass moves by more than kRoundingMass of its standard
// error (+2% of the mass's error variance). Measured: the mass bound keeps a 64² homogeneous
// slab (relit at 59 dB) within 0.01 dB of unrounded weights, where 7 fixed bits cost 0.85 dB.
constexpr double kRoundingRss = 1.0, kRoundingMass = 0.15;

// Whether rounding the kept (term, weight) pairs to `bits` mantissa bits is invisible. The refit
// is stationary on its support (the mass rescale moves it by ~0.1%), so the RSS increase of a
// weight change Δ is ΔᵀQΔ.
bool roundingInvisible(const RowFit& f, const std::vector<std::pair<int, double>>& kept, int bits, double sigma2,
                       const std::vector<double>& massSe, int S) {
  const std::size_t n = kept.size();
  std::vector<double> d(n), mass(std::size_t(S), 0.0);
  for (std::size_t a = 0; a < n; ++a) {
    d[a] = double(roundMantissa(float(kept[a].second), bits)) - kept[a].second;
    mass[std::size_t(f.slot[kept[a].first])] += f.h[std::size_t(kept[a].first)] * d[a];
  }
  for (int s = 0; s < S; ++s)
    if (std::abs(mass[std::size_t(s)]) > kRoundingMass * massSe[std::size_t(s)]) return false;
  double rss = 0;
  for (std::size_t a = 0; a < n; ++a)
    for (std::size_t b = 0; b < n; ++b) rss += d[a] * f.Q(kept[a].first, kept[b].first) * d[b];
  return rss <= kRoundingRss * sigma2;
}

}  // namespace

CodePruningReport pruneCodes(Ltm& ltm, ConstStackView Y, ConstStackView L, const CodePruningOptions& opt) {
  const char* who = "prune_codes";
  checkCoded(ltm, who);
  const BandGeometry& g = ltm.geometry();
  checkAcquisition(Y, L, g, who);
  require(Y.channels == ltm.channels(), who, ": observations have ", Y.channels, " channel(s) but the LTM has ",
          ltm.channels());
  require(opt.significance >= 0 && std::isfinite(opt.significance), who,
          ": significance must be a finite number >= 0, got ", opt.significance);
  require(opt.maxRssIncrease >= 0 && !std::isnan(opt.maxRssIncrease), who, ": max_rss_increase must be >= 0, got ",
          opt.maxRssIncrease);
  require(opt.maxTerms >= 0, who, ": max_terms must be >= 0 (0 = no limit), got ", opt.maxTerms);
  if (opt.weightBits != kAutoWeightBits) checkBits(opt.weightBits, who);
  const std::size_t rowCount = ltm.rowStarts().size() - 1;
  require(opt.rowCaps.empty() || opt.rowCaps.size() == rowCount, who, ": row_caps has ", opt.rowCaps.size(),
          " entries but the LTM has ", rowCount, " rows");
  for (std::size_t r = 0; r < opt.rowCaps.size(); ++r)
    require(opt.rowCaps[r] >= 0 && !std::isnan(opt.rowCaps[r]), who, ": row cap ", r, " is ", opt.rowCaps[r],
            "; caps must be >= 0");

  const LightSeries light(L, who);
  const float saturation = saturationLevel(Y, opt.saturation, who);
  const int C = ltm.channels(), S = ltm.slots(), P = Y.count, w = g.window(), nu = w * w;
  const AtomSet& atoms = ltm.atoms();
  const int wd = atoms.window, off = ltm.atomOffset(), Wc = g.camera().width, Hc = g.camera().height;
  const bool coupled = ltm.coupling() == Coupling::Coupled;
  auto planeFor = [&](int c, int s) { return light.planeOf(coupled ? s : c); };
  // Redundant light (natural skies: frames repeating one scene) resolves few of the window's
  // directions; a term the data cannot see is then cheap to remove only because it is unseen,
  // and light the acquisition did not show sees it missing. Measured, 64² slab under 105
  // sunrise frames (~20 directions resolved): eliminating cost 2 dB of checkerboard-relit
  // PSNR (31.7 → 29.8) at any significance. Such data keep every term (refit and rounding only).
  const int resolved = resolvedDirections(light, g);
  const bool eliminate = opt.minResolvedFraction <= 0 ||
                         resolved >= opt.minResolvedFraction * std::min(light.frames(), nu);

  std::vector<std::vector<CodeTerm>> rows(rowCount);
  std::atomic<std::int64_t> missing{0};
  // Per camera row, summed in row order after the loop: the means in the metadata then do not
  // depend on which thread finished first (a distributed run's file must equal a local one's).
  struct RowSums {
    double rssIncrease = 0, weightBits = 0;
    std::int64_t rssRows = 0, bitRows = 0;
  };
  std::vector<RowSums> rowSums(static_cast<std::size_t>(Hc));
  ProgressTracker progress(Hc, opt.progress);
  const int nthreads = resolveThreads(opt.threads);

  struct Workspace {
    RowFit fit;
    std::vector<Eigen::MatrixXd> ln;  // per light plane: P × ν window series
    std::vector<int> lnPlane;
    Eigen::VectorXd y, w, wTry;
    Eigen::MatrixXd inv;
    std::vector<double> mass0, massSe;
    std::vector<char> finite;  // usable frames of the row's observation
    std::vector<const CodeTerm*> terms;
    std::vector<int> set, trial;
  };
  std::vector<Workspace> work(nthreads);

  parallelFor(0, Hc, nthreads, [&](std::int64_t py, int t) {
    if (progress.cancelled()) return;
    Workspace& ws = work[t];
    RowFit& f = ws.fit;
    double localIncrease = 0, bitsSum = 0;
    std::int64_t localRows = 0, bitRows = 0;
    for (int px = 0; px < Wc; ++px) {
      const Anchor a = g.anchor(px, int(py));
      ws.lnPlane.clear();
      auto windowOf = [&](int plane) -> const Eigen::MatrixXd& {
        for (std::size_t i = 0; i < ws.lnPlane.size(); ++i)
          if (ws.lnPlane[i] == plane) return ws.ln[i];
        const std::size_t i = ws.lnPlane.size();
        ws.lnPlane.push_back(plane);
        if (ws.ln.size() <= i) ws.ln.emplace_back();
        // P × ν, a window cell's series per column: the design below adds whole columns.
        Eigen::MatrixXd& m = ws.ln[i];
        m.setZero(P, nu);
        for (int ci = 0; ci < w; ++ci)
          for (int cj = 0; cj < w; ++cj) {
            if (!g.cellInside(a, ci, cj)) continue;
            const auto cell = g.cell(a, ci, cj);
            const float* s = light.series(plane, std::int64_t(cell[1]) * g.light().width + cell[0]);
            double* col = m.col(ci * w + cj).data();
            for (int p = 0; p < P; ++p) col[p] = s[p];
          }
        return m;
      };
      for (int c = 0; c < C; ++c) {
        ws.terms.clear();
        f.slot.clear();
        f.cap.assign(S, kInf);
        f.capped = false;
        for (int s = 0; s < S; ++s) {
          const std::size_t r = ltm.rowIndex(px, int(py), c, s);
          for (const CodeTerm* e = ltm.termsBegin(r); e != ltm.termsEnd(r); ++e) {
            ws.terms.push_back(e);
            f.slot.push_back(s);
          }
          if (!opt.rowCaps.empty() && std::isfinite(opt.rowCaps[r])) f.cap[s] = opt.rowCaps[r], f.capped = true;
        }
        const int n = int(ws.terms.size());
        if (n == 0) continue;
        // Observations; missing and saturated frames are left out (zero rows in B and y).
        const ObservationGaps gaps = gatherObservation(Y, px, int(py), c, saturation, ws.y, ws.finite);
        if (gaps.nonFinite > 0) ++missing;
        const int frames = P - gaps.nonFinite - gaps.saturated;
        f.Bt.setZero(P, n);
        f.h.assign(n, 0.0);
        for (int e = 0; e < n; ++e) {
          const CodeTerm& term = *ws.terms[e];
          const Eigen::MatrixXd& ln = windowOf(planeFor(c, f.slot[e]));
          const float* atom = atoms.atom(term.atom);
          double onPlane = 0;
          for (int i = 0; i < wd; ++i)
            for (int j = 0; j < wd; ++j) {
              const float v = atom[i * wd + j];
              if (v == 0.f) continue;
              f.Bt.col(e) += double(v) * ln.col((i + off + term.dy) * w + j + off + term.dx);
              if (g.cellInside(a, i + off + term.dy, j + off + term.dx)) onPlane += v;
            }
          f.h[e] = onPlane;
        }
        if (gaps.any())
          for (int p = 0; p < P; ++p)
            if (!ws.finite[std::size_t(p)]) f.Bt.row(p).setZero();
        f.Q.noalias() = f.Bt.transpose() * f.Bt;
        f.q.noalias() = f.Bt.transpose() * ws.y;
        f.yy = ws.y.squaredNorm();

        // Full-support refit, then backward elimination.
        ws.set.resize(n);
        for (int e = 0; e < n; ++e) ws.set[e] = e;
        double rss = f.fit(ws.set, ws.w);
        dropZeros(ws.set, ws.w);
        const double rss0 = rss;
        const double sigma2 = rss0 / double(std::max(1, frames - int(ws.set.size())));
        // Removal cost of term j in an unconstrained refit: α_j² / (Q_FF⁻¹)_jj, and the refit
        // itself α − Q_FF⁻¹ e_j α_j / (Q_FF⁻¹)_jj. Both are exact while the weights are the
        // unconstrained least-squares solution (all positive, no cap binding); otherwise the
        // refit is a full non-negative (capped) solve.
        if (ws.set.size() > 1 && (opt.significance > 0 || opt.maxTerms > 0)) inverseOf(f, ws.set, ws.inv);
        // Mass (what smooth light sees) per slot, and its standard error in the full fit:
        // σ̂² hᵀ Q_FF⁻¹ h over the slot's terms.
        ws.mass0.assign(S, 0.0);
        ws.massSe.assign(S, 0.0);
        for (std::size_t e = 0; e < ws.set.size(); ++e) ws.mass0[f.slot[ws.set[e]]] += f.h[ws.set[e]] * ws.w[std::int64_t(e)];
        if (ws.set.size() > 1 && ws.inv.rows() == std::int64_t(ws.set.size()))
          for (std::size_t a2 = 0; a2 < ws.set.size(); ++a2)
            for (std::size_t b2 = 0; b2 < ws.set.size(); ++b2)
              if (f.slot[ws.set[a2]] == f.slot[ws.set[b2]])
                ws.massSe[f.slot[ws.set[a2]]] += f.h[ws.set[a2]] * ws.inv(a2, b2) * f.h[ws.set[b2]];
        if (ws.set.size() == 1 && f.Q(ws.set[0], ws.set[0]) > 0)
          ws.massSe[f.slot[ws.set[0]]] = f.h[ws.set[0]] * f.h[ws.set[0]] / f.Q(ws.set[0], ws.set[0]);
        for (int s2 = 0; s2 < S; ++s2) ws.massSe[s2] = std::sqrt(std::max(0.0, sigma2 * ws.massSe[s2]));
        auto massMoved = [&](const std::vector<int>& set, const Eigen::VectorXd& wt) {
          std::vector<double> m(S, 0.0);
          for (std::size_t e = 0; e < set.size(); ++e) m[f.slot[set[e]]] += f.h[set[e]] * wt[std::int64_t(e)];
          for (int s2 = 0; s2 < S; ++s2)
            if (std::abs(m[s2] - ws.mass0[s2]) > opt.massTolerance * ws.massSe[s2]) return true;
          return false;
        };
        while (ws.set.size() > 1) {
          const bool forced = opt.maxTerms > 0 && int(ws.set.size()) > opt.maxTerms;
          if (!forced && (opt.significance == 0 || !eliminate)) break;
          const int n = int(ws.set.size());
          int j = 0;
          double bestCost = kInf;
          for (int a = 0; a < n; ++a) {
            const double cost = ws.w[a] * ws.w[a] / std::max(ws.inv(a, a), std::numeric_limits<double>::min());
            if (cost < bestCost) bestCost = cost, j = a;
          }
          ws.trial = ws.set;
          ws.trial.erase(ws.trial.begin() + j);
          bool unconstrained = !f.capped && ws.inv(j, j) > 0;
          if (unconstrained) {
            ws.wTry.resize(n - 1);
            const double step = ws.w[j] / ws.inv(j, j);
            for (int a = 0, b = 0; a < n; ++a)
              if (a != j) ws.wTry[b++] = ws.w[a] - ws.inv(a, j) * step;
            unconstrained = (ws.wTry.array() > 0).all();
          }
          const double rssTry = unconstrained ? f.residual(ws.trial, ws.wTry) : f.fit(ws.trial, ws.wTry);
          if (!forced && (rssTry - rss > opt.significance * sigma2 || rssTry - rss0 > opt.maxRssIncrease * rss0 ||
                          massMoved(ws.trial, ws.wTry)))
            break;
          ws.set.swap(ws.trial);
          ws.w = ws.wTry;
          rss = rssTry;
          if (unconstrained) {
            removeFromInverse(ws.inv, j);
          } else {
            dropZeros(ws.set, ws.w);
            if (ws.set.size() > 1) inverseOf(f, ws.set, ws.inv);
          }
        }
        if (rss0 > 0) localIncrease += (rss - rss0) / rss0, ++localRows;

        // Kept terms in their original order, with the refit's weights.
        std::vector<std::pair<int, double>> kept(ws.set.size());
        for (std::size_t e = 0; e < ws.set.size(); ++e) kept[e] = {ws.set[e], ws.w[std::int64_t(e)]};
        if (opt.keepMass && ws.set.size() < std::size_t(n)) {
          // Removing small positive terms loses mass that the refit does not fully give back:
          // the same sign at every pixel, a bias that smooth light sees over the whole window.
          // Each slot is scaled back to the full fit's mass (within its cap).
          std::vector<double> m(S, 0.0), l1(S, 0.0);
          for (const auto& [e, weight] : kept) m[f.slot[e]] += f.h[e] * weight, l1[f.slot[e]] += weight;
          for (auto& [e, weight] : kept) {
            const int s2 = f.slot[e];
            if (m[s2] > 0) weight *= std::min(ws.mass0[s2] / m[s2], f.cap[s2] / l1[s2]);
          }
        }
        std::sort(kept.begin(), kept.end());
        for (int s = 0; s < S; ++s) rows[ltm.rowIndex(px, int(py), c, s)].clear();
        // Weight precision: fixed, or the fewest bits whose rounding the data cannot see.
        int bits = opt.weightBits;
        if (bits < 0) {
          bits = kAutoBitsMax;
          for (int b = kAutoBitsMin; b < kAutoBitsMax; ++b)
            if (roundingInvisible(f, kept, b, sigma2, ws.massSe, S)) {
              bits = b;
              break;
            }
        }
        bitsSum += bits, ++bitRows;
        // Rounding to nearest may lift a capped slot above its cap: such slots truncate instead.
        std::vector<double> rounded(S, 0.0);
        for (const auto& [e, weight] : kept) rounded[f.slot[e]] += roundMantissa(float(weight), bits);
        for (const auto& [e, weight] : kept) {
          CodeTerm term = *ws.terms[e];
          const int s2 = f.slot[e];
          term.weight = rounded[s2] > f.cap[s2] ? truncateMantissa(float(std::min(weight, f.cap[s2])), bits)
                                                : roundMantissa(float(weight), bits);
          if (term.weight > 0) rows[ltm.rowIndex(px, int(py), c, s2)].push_back(term);
        }
      }
    }
    progress.advance(1);
    rowSums[std::size_t(py)] = {localIncrease, bitsSum, localRows, bitRows};
  });
  progress.finish();
  progress.throwIfCancelled(who);
  double rssIncreaseSum = 0, weightBitsSum = 0;
  std::int64_t rssRows = 0, weightBitRows = 0;
  for (const RowSums& r : rowSums) {
    rssIncreaseSum += r.rssIncrease;
    weightBitsSum += r.weightBits;
    rssRows += r.rssRows;
    weightBitRows += r.bitRows;
  }

  CodePruningReport report;
  report.termsBefore = std::int64_t(ltm.terms().size());
  std::vector<std::uint64_t> rowStart(rowCount + 1, 0);
  std::vector<CodeTerm> terms;
  std::size_t total = 0;
  for (const auto& r : rows) total += r.size();
  terms.reserve(total);
  for (std::size_t r = 0; r < rowCount; ++r) {
    terms.insert(terms.end(), rows[r].begin(), rows[r].end());
    rowStart[r + 1] = terms.size();
  }
  report.termsAfter = std::int64_t(terms.size());
  report.meanTermsBefore = double(report.termsBefore) / double(std::max<std::size_t>(1, rowCount));
  report.meanTermsAfter = double(report.termsAfter) / double(std::max<std::size_t>(1, rowCount));
  report.meanRssIncrease = rssRows > 0 ? rssIncreaseSum / double(rssRows) : 0.0;
  report.resolvedDirections = resolved;
  report.eliminated = eliminate;
  report.meanWeightBits = weightBitRows > 0 ? weightBitsSum / double(weightBitRows) : 0.0;
  report.pixelsMissingFrames = missing.load();

  Metadata md = ltm.metadata();
  Ltm out = Ltm::fromCodes(g, C, ltm.atomSet(), std::move(rowStart), std::move(terms), ltm.coupling());
  md["mean_terms"] = report.meanTermsAfter;
  md["pruned_terms_before"] = report.termsBefore;
  md["pruned_mean_terms_before"] = report.meanTermsBefore;
  md["pruned_significance"] = opt.significance;
  md["pruned_max_rss_increase"] = opt.maxRssIncrease;
  md["pruned_max_terms"] = std::int64_t(opt.maxTerms);
  md["pruned_mean_rss_increase"] = report.meanRssIncrease;
  md["pruned_resolved_directions"] = std::int64_t(resolved);
  md["pruned_elimination"] = std::int64_t(eliminate ? 1 : 0);
  if (opt.weightBits >= 0) md["weight_bits"] = std::int64_t(opt.weightBits);
  else md["weight_bits"] = std::string("auto");
  md["mean_weight_bits"] = report.meanWeightBits;
  out.metadata() = std::move(md);
  out.setColorSpace(ltm.colorSpace());
  ltm = std::move(out);
  return report;
}

CodePruningReport pruneCodes(Ltm& ltm, int maxTerms, int weightBits) {
  const char* who = "prune_codes";
  checkCoded(ltm, who);
  require(maxTerms >= 0, who, ": max_terms must be >= 0 (0 = no limit), got ", maxTerms);
  checkBits(weightBits, who);
  const std::size_t rowCount = ltm.rowStarts().size() - 1;
  CodePruningReport report;
  report.termsBefore = std::int64_t(ltm.terms().size());
  std::vector<std::uint64_t> rowStart(rowCount + 1, 0);
  std::vector<CodeTerm> terms;
  terms.reserve(ltm.terms().size());
  std::vector<CodeTerm> row;
  for (std::size_t r = 0; r < rowCount; ++r) {
    row.assign(ltm.termsBegin(r), ltm.termsEnd(r));
    if (maxTerms > 0 && int(row.size()) > maxTerms) {
      // The maxTerms largest weights, kept in their original order.
      std::vector<float> sorted;
      for (const auto& e : row) sorted.push_back(e.weight);
      std::nth_element(sorted.begin(), sorted.begin() + (maxTerms - 1), sorted.end(), std::greater<float>());
      const float cut = sorted[maxTerms - 1];
      int above = 0;
      for (const auto& e : row) above += e.weight > cut ? 1 : 0;
      int ties = maxTerms - above;  // equal weights at the cut: the first ones win
      std::vector<CodeTerm> keep;
      for (const auto& e : row)
        if (e.weight > cut || (e.weight == cut && ties-- > 0)) keep.push_back(e);
      row.swap(keep);
    }
    for (auto& e : row) e.weight = roundMantissa(e.weight, weightBits);
    row.erase(std::remove_if(row.begin(), row.end(), [](const CodeTerm& e) { return !(e.weight > 0); }), row.end());
    terms.insert(terms.end(), row.begin(), row.end());
    rowStart[r + 1] = terms.size();
  }
  report.termsAfter = std::int64_t(terms.size());
  report.meanTermsBefore = double(report.termsBefore) / double(std::max<std::size_t>(1, rowCount));
  report.meanTermsAfter = double(report.termsAfter) / double(std::max<std::size_t>(1, rowCount));
  Metadata md = ltm.metadata();
  Ltm out = Ltm::fromCodes(ltm.geometry(), ltm.channels(), ltm.atomSet(), std::move(rowStart), std::move(terms),
                           ltm.coupling());
  md["mean_terms"] = report.meanTermsAfter;
  md["pruned_terms_before"] = report.termsBefore;
  md["pruned_mean_terms_before"] = report.meanTermsBefore;
  md["pruned_max_terms"] = std::int64_t(maxTerms);
  md["weight_bits"] = std::int64_t(weightBits);
  out.metadata() = std::move(md);
  out.setColorSpace(ltm.colorSpace());
  ltm = std::move(out);
  return report;
}

}  // namespace vitrail
