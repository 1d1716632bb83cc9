// SPDX-License-Identifier: Apache-2.0
// Bindings of the recoveries (eq. 7 here; the sparse ones join as they land).
#include "common.h"
#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/code_pruning.h"
#include "vitrail/recovery/sparse.h"

#include <cmath>

namespace vitrail::python {

void parseMu(const py::object& mu, SparseRecoveryOptions& opt, const char* who) {
  const std::string w(who);
  if (mu.is_none()) {
    opt.muRule = MuRule::Unbounded;
  } else if (py::isinstance<py::str>(mu)) {
    const std::string rule = mu.cast<std::string>();
    if (rule == "auto") opt.muRule = MuRule::Auto;
    else if (rule == "unbounded" || rule == "inf") opt.muRule = MuRule::Unbounded;
    else throw py::value_error(w + ": mu must be 'auto', 'unbounded', a number or an (H_c, W_c, C) array; got '" + rule + "'");
  } else if (py::isinstance<py::float_>(mu) || py::isinstance<py::int_>(mu)) {
    const double v = mu.cast<double>();
    if (std::isinf(v) && v > 0) opt.muRule = MuRule::Unbounded;
    else opt.muRule = MuRule::Fixed, opt.mu = v;
  } else {
    FloatArray ma = asFloatArray(mu, (w + ": mu").c_str());
    ConstImageView mv = imageView(ma, (w + ": mu").c_str());
    opt.muRule = MuRule::PerPixel;
    opt.muMap = Image(mv.height, mv.width, mv.channels);
    std::copy(mv.data, mv.data + mv.count(), opt.muMap.data());
  }
}

int parseWeightBits(const py::object& bits, const char* who) {
  if (py::isinstance<py::str>(bits)) {
    if (bits.cast<std::string>() == "auto") return kAutoWeightBits;
  } else if (py::isinstance<py::int_>(bits) && !py::isinstance<py::bool_>(bits)) {
    const int b = bits.cast<int>();
    if (b >= 0 && b <= 23) return b;
  }
  throw py::value_error(std::string(who) + ": weight_bits must be 'auto' or an int in [0, 23] (float32 mantissa bits), got " +
                        std::string(py::repr(bits)));
}

void parseShiftMode(const std::string& mode, SparseRecoveryOptions& opt, const char* who) {
  if (mode == "auto") opt.shiftMode = ShiftMode::Auto;
  else if (mode == "average") opt.shiftMode = ShiftMode::Average;
  else if (mode == "joint") opt.shiftMode = ShiftMode::Joint;
  else throw py::value_error(std::string(who) + ": shift_mode must be 'auto', 'average' or 'joint', got '" + mode + "'");
}

void bindRecovery(py::module_& m) {
  m.def("prune_codes", [](Ltm& ltm, py::object Y, py::object L, double significance, double maxRssIncrease,
                          double massTolerance, bool keepMass, double minResolvedFraction, int maxTerms, py::object weightBits,
                          int threads,
                          py::object progress) {
        FloatArray ya = asFloatArray(Y, "prune_codes: Y"), la = asFloatArray(L, "prune_codes: L");
        ConstStackView yv = stackView(ya, "prune_codes: Y (observations)");
        ConstStackView lv = stackView(la, "prune_codes: L (illuminations)");
        CodePruningOptions opt;
        opt.significance = significance;
        opt.maxRssIncrease = maxRssIncrease;
        opt.massTolerance = massTolerance;
        opt.keepMass = keepMass;
        opt.minResolvedFraction = minResolvedFraction;
        opt.maxTerms = maxTerms;
        opt.weightBits = parseWeightBits(weightBits, "prune_codes");
        opt.threads = threads;
        PyProgress cb(progress);
        opt.progress = cb.get();
        Ltm out = ltm;
        runWithProgress(cb, [&] { return pruneCodes(out, yv, lv, opt); });
        return out;
      },
      py::arg("ltm"), py::arg("Y"), py::arg("L"), py::kw_only(), py::arg("significance") = CodePruningOptions{}.significance,
      py::arg("max_rss_increase") = CodePruningOptions{}.maxRssIncrease,
      py::arg("mass_tolerance") = CodePruningOptions{}.massTolerance,
      py::arg("keep_mass") = CodePruningOptions{}.keepMass,
      py::arg("min_resolved_fraction") = CodePruningOptions{}.minResolvedFraction, py::arg("max_terms") = 0,
      py::arg("weight_bits") = "auto", py::arg("threads") = 0, py::arg("progress") = py::none(),
      R"doc(Compact codes: a new coded Ltm whose rows are pruned by backward elimination against the data
(Y, L) they were recovered from, each removal an F-test (RSS increase <= significance x the row's noise
variance, total <= max_rss_increase x the full fit's RSS, each slot's mass within mass_tolerance
standard errors of the full fit's), the kept terms refit by non-negative least squares and scaled back to
the full fit's mass (keep_mass). Elimination runs only when the illuminations resolve at least
min_resolved_fraction of min(P, nu) directions (natural skies resolve ~1/4: their rows are only refit
and rounded; metadata pruned_elimination, pruned_resolved_directions). max_terms forces removals;
weights rounded to weight_bits mantissa bits: 'auto' (per row the
fewest, 3 to 10, whose rounding the data cannot see: RSS +<= 1 x noise variance, each mass moved
<= 0.15 standard error; metadata mean_weight_bits) or a fixed int (23 = exact).
The result's metadata records pruned_* figures.)doc");
  m.def("prune_codes_by_weight", [](Ltm& ltm, int maxTerms, int weightBits) {
        Ltm out = ltm;
        py::gil_scoped_release release;
        pruneCodes(out, maxTerms, weightBits);
        return out;
      },
      py::arg("ltm"), py::kw_only(), py::arg("max_terms") = 0, py::arg("weight_bits") = 23,
      "Data-free compaction: keeps each row's max_terms largest weights (0 = all; no refit) and rounds "
      "weights to weight_bits mantissa bits.");
  m.def("recover_banded", [](py::object Y, py::object L, const BandGeometry& g, int threads, double tolerance,
                             bool warmStart, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_banded: Y"), la = asFloatArray(L, "recover_banded: L");
        ConstStackView yv = stackView(ya, "recover_banded: Y (observations)");
        ConstStackView lv = stackView(la, "recover_banded: L (illuminations)");
        PyProgress cb(progress);
        BandedRecoveryOptions opt;
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.warmStart = warmStart;
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverBanded(yv, lv, g, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("threads") = 0,
      py::arg("tolerance") = 1e-10, py::arg("warm_start") = true, py::arg("progress") = py::none(),
      R"doc(Controlled one-off recovery, eq. (7): per pixel and channel, exact non-negative least squares
over its window. Y is (P, H_c, W_c, C), L is (P, H_l, W_l, C) or (P, H_l, W_l, 1). Returns an Ltm whose
metadata reports under-determination (P <= nu), solver outcomes and warnings.)doc");

  m.def("recover_sparse", [](py::object Y, py::object L, const BandGeometry& g, const Dictionary& dict,
                             py::object mu, int shift, const std::string& shiftMode, bool coupled, double muScale,
                             int threads, double tolerance, bool warmStart, bool prune, double pruneSignificance,
                             double pruneMaxRssIncrease, int maxTerms, py::object weightBits, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_sparse: Y"), la = asFloatArray(L, "recover_sparse: L");
        ConstStackView yv = stackView(ya, "recover_sparse: Y (observations)");
        ConstStackView lv = stackView(la, "recover_sparse: L (illuminations)");
        SparseRecoveryOptions opt;
        parseMu(mu, opt, "recover_sparse");
        parseShiftMode(shiftMode, opt, "recover_sparse");
        opt.shift = shift;
        opt.coupled = coupled;
        opt.muScale = muScale;
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.warmStart = warmStart;
        opt.prune = prune;
        opt.pruning.significance = pruneSignificance;
        opt.pruning.maxRssIncrease = pruneMaxRssIncrease;
        opt.pruning.maxTerms = maxTerms;
        opt.pruning.weightBits = parseWeightBits(weightBits, "recover_sparse");
        PyProgress cb(progress);
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverSparse(yv, lv, g, dict, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::arg("dictionary"), py::arg("mu") = "auto",
      py::arg("shift") = 0, py::kw_only(), py::arg("shift_mode") = "auto", py::arg("coupled") = false,
      py::arg("mu_scale") = 1.0, py::arg("threads") = 0, py::arg("tolerance") = 1e-8, py::arg("warm_start") = true,
      py::arg("prune") = SparseRecoveryOptions{}.prune,
      py::arg("prune_significance") = CodePruningOptions{}.significance,
      py::arg("prune_max_rss_increase") = CodePruningOptions{}.maxRssIncrease,
      py::arg("max_terms") = CodePruningOptions{}.maxTerms, py::arg("weight_bits") = "auto",
      py::arg("progress") = py::none(),
      R"doc(Sparse recovery in a material dictionary, eqs. (10)-(12); returns a coded Ltm.

mu: 'auto' (uncapped fit; outlier masses above mu_scale x the 99th percentile capped), a number, an
(H_c, W_c, C) array, or 'unbounded'/None. shift: delta of eq. (11) (translations in
[-delta, delta]^2), combined by 'average' (the Appendix) or 'joint' (one solve over all
translated atoms); 'auto' takes joint when P > support^2 (the dictionary's), else the centre window only. coupled: eq. (12), three codes per output channel over the RGB window.
prune (default on): compact codes, each row pruned by backward elimination on the same data and refit
(see prune_codes for prune_significance, prune_max_rss_increase, max_terms, weight_bits).)doc");
}

}  // namespace vitrail::python
