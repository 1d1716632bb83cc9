// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/ensemble.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <optional>
#include <random>
#include <string>
#include <tuple>

#include "vitrail/model/error.h"
#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/windows.h"
#include "vitrail/relight/relight.h"

namespace vitrail {

int autoEnsembleMembers(int frames, int windowCells) {
  return 3 * std::int64_t(frames) < std::int64_t(windowCells) ? EnsembleOptions{}.members : 0;
}

std::vector<std::vector<int>> ensembleSubsets(int frames, const EnsembleOptions& opt) {
  require(opt.members >= 1, "recover_sparse: ensemble needs at least 1 member, got ", opt.members);
  require(opt.fraction > 0 && opt.fraction <= 1, "recover_sparse: ensemble_fraction must be in (0, 1], got ",
          opt.fraction);
  require(frames >= 1, "recover_sparse: an ensemble needs frames, got ", frames);
  const int keep = std::max(1, int(std::lround(opt.fraction * frames)));
  // A generator whose sequence the standard fixes (mt19937_64), and a partial Fisher–Yates draw
  // written out (std::shuffle's draws are the library's own): the same seed gives the same
  // subsets with any standard library.
  std::mt19937_64 rng(opt.seed);
  std::vector<std::vector<int>> subsets(std::size_t(opt.members));
  std::vector<int> order(static_cast<std::size_t>(frames));
  for (auto& subset : subsets) {
    std::iota(order.begin(), order.end(), 0);
    for (int i = 0; i < keep; ++i) {
      const int j = i + int(rng() % std::uint64_t(frames - i));
      std::swap(order[std::size_t(i)], order[std::size_t(j)]);
    }
    subset.assign(order.begin(), order.begin() + keep);
    std::sort(subset.begin(), subset.end());
  }
  return subsets;
}

namespace {

ImageStack framesOf(ConstStackView S, const std::vector<int>& frames) {
  ImageStack out(int(frames.size()), S.height, S.width, S.channels);
  const std::size_t n = S.frameStride();
  for (std::size_t i = 0; i < frames.size(); ++i)
    std::copy_n(S.data + std::size_t(frames[i]) * n, n, out.data() + i * n);
  return out;
}

// Statistics that add up over members, and those whose worst member speaks for the ensemble.
constexpr const char* kSummed[] = {"solves", "solver_failures", "fallbacks", "working_set_solves",
                                   "working_set_atoms_added"};
constexpr const char* kWorst[] = {"max_kkt_violation", "max_window_condition", "ill_conditioned_windows",
                                  "uniform_light_unseen_windows", "pixels_missing_frames", "saturated_observations"};

// The held-out sums of the mass calibration's least squares in w: for residuals r = y − T ℓ of
// the mean's member (re) and of eq. (7)'s (r7), the mix's residual is r7 + w (re − r7).
struct HeldOutFit {
  double num = 0, den = 0;
  std::int64_t frames = 0;
  void add(const Ltm& sparseMember, const Ltm& bandedMember, ConstStackView Y, ConstStackView L, int frame,
           float saturation, int threads) {
    const Image pe = relight(sparseMember, L.frame(frame), threads);
    const Image p7 = relight(bandedMember, L.frame(frame), threads);
    const float* y = Y.data + std::size_t(frame) * Y.frameStride();
    const std::size_t n = Y.frameStride();
    for (std::size_t i = 0; i < n; ++i) {
      if (!usableObservation(y[i], saturation)) continue;
      const double re = double(y[i]) - pe.data()[i], r7 = double(y[i]) - p7.data()[i], d = re - r7;
      num -= r7 * d;
      den += d * d;
    }
    ++frames;
  }
  double weight() const { return den > 0 && std::isfinite(num / den) ? std::clamp(num / den, 0.0, 1.0) : 1.0; }
};

}  // namespace

Ltm recoverSparseEnsemble(ConstStackView Y, ConstStackView L, const BandGeometry& g, const Dictionary& dict,
                          const SparseRecoveryOptions& sparse, const EnsembleOptions& opt) {
  checkAcquisition(Y, L, g, "recover_sparse");
  const std::vector<std::vector<int>> subsets = ensembleSubsets(Y.count, opt);
  const int M = opt.members;
  // Each member is merged as soon as it is solved and then released: memory holds the union of
  // the codes so far and one member, not M LTMs. Per row, the terms sorted by (shift, atom), each
  // with the sum of its weights over the members so far.
  struct Sum {
    CodeTerm term;
    double weight;
  };
  const auto before = [](const CodeTerm& a, const CodeTerm& b) {
    return std::make_tuple(a.dy, a.dx, a.atom) < std::make_tuple(b.dy, b.dx, b.atom);
  };
  std::vector<std::vector<Sum>> sums;
  std::vector<Metadata> metas;
  std::vector<CodeTerm> row;
  std::vector<Sum> merged;
  std::optional<Ltm> shape;  // the first member, emptied of codes: geometry, channels, atoms, coupling
  BandedRecoveryOptions banded;
  banded.threads = sparse.threads;
  banded.saturation = sparse.saturation;
  // Held-out frames test how a model generalises only if the kept frames do not predict them by
  // the light alone: controlled patterns resolve as many directions as frames at a tenth of the
  // strongest's scale, skies one or two (their frames repeat one scene, and the held-out fit would
  // reward eq. (7) for fitting the sky, not the window). Calibrate only the former.
  // And only with few frames (3 P < ν_d, where the ensemble is on by default): there every case
  // measured gained; near P = ν the held-out fit, blind to the mass that zero-mean patterns never
  // probe, took enough of eq. (7) to lose 1.6 dB on a floodlight (docs/decisions.md).
  const bool fewFrames = autoEnsembleMembers(Y.count, dict.window() * dict.window()) > 0;
  const int directions =
      opt.calibrateMass && fewFrames ? resolvedDirections(LightSeries(L, "recover_sparse"), g, 1e-2) : 0;
  const bool calibrate = opt.calibrateMass && fewFrames && 4 * directions >= 3 * std::min(Y.count, g.nu());
  const float saturation = calibrate ? saturationLevel(Y, sparse.saturation, "recover_sparse") : 0.f;
  HeldOutFit heldOut;
  for (int m = 0; m < M; ++m) {
    SparseRecoveryOptions o = sparse;
    if (sparse.progress) o.progress = [&, m](double f) { return sparse.progress((m + f) / M); };
    const ImageStack Ym = framesOf(Y, subsets[std::size_t(m)]), Lm = framesOf(L, subsets[std::size_t(m)]);
    const Ltm member = recoverSparse(Ym.view(), Lm.view(), g, dict, o);
    const std::size_t rows = member.rowStarts().size() - 1;
    if (m == 0) {
      sums.resize(rows);
      shape = Ltm::fromCodes(member.geometry(), member.channels(), member.atomSet(),
                             std::vector<std::uint64_t>(rows + 1, 0), {}, member.coupling());
    }
    metas.push_back(member.metadata());
    const std::vector<int>& kept = subsets[std::size_t(m)];
    if (calibrate && int(kept.size()) < Y.count) {
      const Ltm bandedMember = recoverBanded(Ym.view(), Lm.view(), g, banded);
      for (int p = 0; p < Y.count; ++p)
        if (!std::binary_search(kept.begin(), kept.end(), p))
          heldOut.add(member, bandedMember, Y, L, p, saturation, sparse.threads);
    }
    for (std::size_t r = 0; r < rows; ++r) {
      row.assign(member.termsBegin(r), member.termsEnd(r));
      std::sort(row.begin(), row.end(), before);
      std::vector<Sum>& acc = sums[r];
      merged.clear();
      // Two sorted lists merged; equal (shift, atom) summed (also within one member's row).
      const auto push = [&](const CodeTerm& t, double w) {
        if (!merged.empty() && !before(merged.back().term, t) && !before(t, merged.back().term))
          merged.back().weight += w;
        else
          merged.push_back(Sum{t, w});
      };
      std::size_t i = 0, j = 0;
      while (i < acc.size() || j < row.size()) {
        if (j == row.size() || (i < acc.size() && !before(row[j], acc[i].term)))
          push(acc[i].term, acc[i].weight), ++i;
        else
          push(row[j], row[j].weight), ++j;
      }
      acc.assign(merged.begin(), merged.end());
    }
  }

  // Each weight the members' mean (a term a member lacks counts as its zero).
  const std::size_t rows = sums.size();
  std::vector<std::uint64_t> rowStart(rows + 1, 0);
  std::vector<CodeTerm> terms;
  for (std::size_t r = 0; r < rows; ++r) {
    for (const Sum& s : sums[r]) {
      CodeTerm t = s.term;
      t.weight = float(s.weight / M);
      if (t.weight > 0) terms.push_back(t);
    }
    std::vector<Sum>().swap(sums[r]);
    rowStart[r + 1] = terms.size();
  }
  const double w = heldOut.weight();
  if (calibrate && heldOut.frames > 0 && w < 1) {
    // Each (pixel, channel)'s rows (its S slots, consecutive) scaled to the calibrated mass.
    const Ltm mean = Ltm::fromCodes(shape->geometry(), shape->channels(), shape->atomSet(), rowStart, terms,
                                    shape->coupling());
    const Image flood(L.height, L.width, L.channels, 1.f);  // relights each row's mass
    const Image massMean = relight(mean, flood.view(), sparse.threads);
    const Image mass7 = relight(recoverBanded(Y, L, g, banded), flood.view(), sparse.threads);
    const std::size_t slots = rows / (std::size_t(g.cameraPixels()) * std::size_t(shape->channels()));
    for (std::size_t r = 0; r < rows; ++r) {
      const float me = massMean.data()[r / slots], m7 = mass7.data()[r / slots];
      if (!(me > 0)) continue;
      const double scale = (w * me + (1 - w) * double(m7)) / me;
      for (std::uint64_t t = rowStart[r]; t < rowStart[r + 1]; ++t) terms[t].weight = float(terms[t].weight * scale);
    }
  }
  Ltm out = Ltm::fromCodes(shape->geometry(), shape->channels(), shape->atomSet(), std::move(rowStart),
                           std::move(terms), shape->coupling());

  Metadata& md = out.metadata();
  md = metas.front();
  // Figures every member reports, of the same type (a key one lacks is left as the first's).
  const auto each = [&](const char* k, auto&& f) {
    for (const Metadata& mm : metas) {
      auto it = mm.find(k);
      if (it != mm.end() && it->second.index() == md[k].index()) f(it->second);
    }
  };
  for (const char* k : kSummed) {
    if (!md.count(k) || !std::holds_alternative<std::int64_t>(md[k])) continue;
    std::int64_t total = 0;
    each(k, [&](const MetaValue& v) { total += std::get<std::int64_t>(v); });
    md[k] = total;
  }
  for (const char* k : kWorst) {
    if (!md.count(k)) continue;
    each(k, [&](const MetaValue& v) {
      if (std::holds_alternative<double>(v)) md[k] = std::max(std::get<double>(md[k]), std::get<double>(v));
      if (std::holds_alternative<std::int64_t>(v))
        md[k] = std::max(std::get<std::int64_t>(md[k]), std::get<std::int64_t>(v));
    });
  }
  if (md.count("min_uniform_light_seen") && std::holds_alternative<double>(md["min_uniform_light_seen"]))
    each("min_uniform_light_seen", [&](const MetaValue& v) {
      md["min_uniform_light_seen"] = std::min(std::get<double>(md["min_uniform_light_seen"]), std::get<double>(v));
    });
  // Warnings: every member's, once each.
  md.erase("warning");
  std::vector<std::string> seen;
  for (const Metadata& mm : metas) {
    auto it = mm.find("warning");
    if (it == mm.end() || !std::holds_alternative<std::string>(it->second)) continue;
    const std::string& text = std::get<std::string>(it->second);
    for (std::size_t a = 0; a <= text.size();) {
      const std::size_t b = std::min(text.find('\n', a), text.size());
      const std::string line = text.substr(a, b - a);
      if (!line.empty() && std::find(seen.begin(), seen.end(), line) == seen.end()) {
        seen.push_back(line);
        addWarning(out, line);
      }
      a = b + 1;
    }
  }
  md["patterns"] = std::int64_t(Y.count);
  md["mean_terms"] = double(out.terms().size()) / double(std::max<std::size_t>(1, rows));
  md["ensemble_members"] = std::int64_t(M);
  md["ensemble_fraction"] = opt.fraction;
  md["ensemble_seed"] = std::int64_t(opt.seed);
  std::string list;
  for (const auto& subset : subsets) {
    if (!list.empty()) list += ';';
    for (std::size_t i = 0; i < subset.size(); ++i) list += (i ? "," : "") + std::to_string(subset[i]);
  }
  md["ensemble_subsets"] = list;
  if (opt.calibrateMass) md["ensemble_mass_calibrated"] = std::int64_t(calibrate);
  if (opt.calibrateMass && fewFrames) md["ensemble_frame_directions"] = std::int64_t(directions);
  if (calibrate) {
    md["ensemble_mass_weight"] = w;
    md["ensemble_mass_heldout_frames"] = heldOut.frames;
  }
  return out;
}

}  // namespace vitrail
