// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/ensemble.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>
#include <string>
#include <tuple>

#include "vitrail/model/error.h"
#include "vitrail/recovery/banded.h"

namespace vitrail {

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

}  // namespace

Ltm recoverSparseEnsemble(ConstStackView Y, ConstStackView L, const BandGeometry& g, const Dictionary& dict,
                          const SparseRecoveryOptions& sparse, const EnsembleOptions& opt) {
  checkAcquisition(Y, L, g, "recover_sparse");
  const std::vector<std::vector<int>> subsets = ensembleSubsets(Y.count, opt);
  const int M = opt.members;
  std::vector<Ltm> members;
  members.reserve(std::size_t(M));
  for (int m = 0; m < M; ++m) {
    SparseRecoveryOptions o = sparse;
    if (sparse.progress) o.progress = [&, m](double f) { return sparse.progress((m + f) / M); };
    const ImageStack Ym = framesOf(Y, subsets[std::size_t(m)]), Lm = framesOf(L, subsets[std::size_t(m)]);
    members.push_back(recoverSparse(Ym.view(), Lm.view(), g, dict, o));
  }

  // Row by row: the members' terms, equal (atom, shift) merged, each weight the members' mean.
  const Ltm& first = members.front();
  const std::size_t rows = first.rowStarts().size() - 1;
  std::vector<std::uint64_t> rowStart(rows + 1, 0);
  std::vector<CodeTerm> terms, row;
  const auto key = [](const CodeTerm& t) { return std::make_tuple(t.dy, t.dx, t.atom); };
  for (std::size_t r = 0; r < rows; ++r) {
    row.clear();
    for (const Ltm& ltm : members) row.insert(row.end(), ltm.termsBegin(r), ltm.termsEnd(r));
    std::sort(row.begin(), row.end(), [&](const CodeTerm& a, const CodeTerm& b) { return key(a) < key(b); });
    for (std::size_t i = 0; i < row.size();) {
      double sum = 0;
      std::size_t j = i;
      for (; j < row.size() && key(row[j]) == key(row[i]); ++j) sum += row[j].weight;
      CodeTerm t = row[i];
      t.weight = float(sum / M);
      if (t.weight > 0) terms.push_back(t);
      i = j;
    }
    rowStart[r + 1] = terms.size();
  }
  Ltm out = Ltm::fromCodes(first.geometry(), first.channels(), first.atomSet(), std::move(rowStart),
                           std::move(terms), first.coupling());

  Metadata& md = out.metadata();
  md = first.metadata();
  for (const char* k : kSummed) {
    if (!md.count(k)) continue;
    std::int64_t total = 0;
    for (const Ltm& ltm : members) total += std::get<std::int64_t>(ltm.metadata().at(k));
    md[k] = total;
  }
  for (const char* k : kWorst) {
    if (!md.count(k)) continue;
    for (const Ltm& ltm : members) {
      const MetaValue& v = ltm.metadata().at(k);
      if (std::holds_alternative<double>(v)) md[k] = std::max(std::get<double>(md[k]), std::get<double>(v));
      if (std::holds_alternative<std::int64_t>(v))
        md[k] = std::max(std::get<std::int64_t>(md[k]), std::get<std::int64_t>(v));
    }
  }
  if (md.count("min_uniform_light_seen"))
    for (const Ltm& ltm : members)
      md["min_uniform_light_seen"] = std::min(std::get<double>(md["min_uniform_light_seen"]),
                                              std::get<double>(ltm.metadata().at("min_uniform_light_seen")));
  // Warnings: every member's, once each.
  md.erase("warning");
  std::vector<std::string> seen;
  for (const Ltm& ltm : members) {
    auto it = ltm.metadata().find("warning");
    if (it == ltm.metadata().end()) continue;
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
  return out;
}

}  // namespace vitrail
