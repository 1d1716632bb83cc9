// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/code_pruning.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <mutex>

#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/windows.h"
#include "row_pruning.h"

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

constexpr double kInf = std::numeric_limits<double>::infinity();

void checkCoded(const Ltm& ltm, const char* who) {
  require(ltm.kind() == LtmKind::Coded, who, ": the LTM is banded; only coded LTMs have terms to prune");
}

void checkBits(int bits, const char* who) {
  require(bits >= 0 && bits <= 23, who, ": weight_bits must be in [0, 23] (float32 mantissa bits), got ", bits);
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
  // PSNR (31.7 → 29.8) at any significance. Such data keep every term and its weight (rounding only).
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
    detail::RowProblem problem;
    detail::RowPruner pruner;
    detail::PrunedRow pruned;
    Eigen::MatrixXd Bt;                // P × terms: column e is term e's design row
    std::vector<Eigen::MatrixXd> ln;  // per light plane: P × ν window series
    std::vector<int> lnPlane;
    Eigen::VectorXd y;
    std::vector<char> finite;  // usable frames of the row's observation
    std::vector<const CodeTerm*> terms;
  };
  std::vector<Workspace> work(nthreads);

  parallelFor(0, Hc, nthreads, [&](std::int64_t py, int t) {
    if (progress.cancelled()) return;
    Workspace& ws = work[t];
    detail::RowProblem& f = ws.problem;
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
        f.frames = P - gaps.nonFinite - gaps.saturated;
        f.weights.resize(n);
        for (int e = 0; e < n; ++e) f.weights[e] = ws.terms[e]->weight;
        ws.Bt.setZero(P, n);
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
              ws.Bt.col(e) += double(v) * ln.col((i + off + term.dy) * w + j + off + term.dx);
              if (g.cellInside(a, i + off + term.dy, j + off + term.dx)) onPlane += v;
            }
          f.h[e] = onPlane;
        }
        if (gaps.any())
          for (int p = 0; p < P; ++p)
            if (!ws.finite[std::size_t(p)]) ws.Bt.row(p).setZero();
        f.Q.noalias() = ws.Bt.transpose() * ws.Bt;
        f.q.noalias() = ws.Bt.transpose() * ws.y;
        f.yy = ws.y.squaredNorm();

        ws.pruner.prune(f, S, eliminate, opt, ws.pruned);
        if (ws.pruned.hasRss) localIncrease += ws.pruned.rssIncrease, ++localRows;
        bitsSum += ws.pruned.bits, ++bitRows;
        for (int s = 0; s < S; ++s) rows[ltm.rowIndex(px, int(py), c, s)].clear();
        for (const auto& [e, weight] : ws.pruned.kept) {
          CodeTerm term = *ws.terms[e];
          term.weight = weight;
          rows[ltm.rowIndex(px, int(py), c, f.slot[e])].push_back(term);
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
  detail::describePruning(md, report, opt);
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
