// SPDX-License-Identifier: Apache-2.0
// Bindings of recovery/code_pruning.h: prune_codes (against the data) and prune_codes_by_weight.
#include "../common.h"
#include "vitrail/recovery/code_pruning.h"

namespace vitrail::python {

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

void bindRecoveryCodePruning(py::module_& m) {
  m.def("prune_codes", [](Ltm& ltm, py::object Y, py::object L, double significance, double maxRssIncrease,
                          double massTolerance, bool keepMass, double minResolvedFraction, int maxTerms, py::object weightBits,
                          int threads, py::object saturation, py::object progress) {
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
        opt.saturation = parseSaturation(saturation, "prune_codes");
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
      py::arg("min_resolved_fraction") = CodePruningOptions{}.minResolvedFraction,
      py::arg("max_terms") = CodePruningOptions{}.maxTerms, py::arg("weight_bits") = "auto",
      py::arg("threads") = CodePruningOptions{}.threads, py::arg("saturation") = "auto",
      py::arg("progress") = py::none(),
      R"doc(Compact codes: a new coded Ltm whose rows are pruned by backward elimination against the data
(Y, L) they were recovered from, each removal an F-test (RSS increase <= significance x the row's noise
variance, total <= max_rss_increase x the full fit's RSS, each slot's mass within mass_tolerance
standard errors of the full fit's), the kept terms refit by non-negative least squares and scaled back to
the full fit's mass (keep_mass). Elimination runs only when the illuminations resolve at least
min_resolved_fraction of min(P, nu) directions (natural skies resolve ~1/4: their rows keep their
weights, only rounded; metadata pruned_elimination, pruned_resolved_directions). max_terms forces removals;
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
}

}  // namespace vitrail::python
