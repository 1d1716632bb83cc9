// SPDX-License-Identifier: Apache-2.0
// Bindings of recovery/sparse.h: recover_sparse (eqs. 10-12), and the parsers of its mu and
// shift_mode arguments that recover_tiled shares (common.h).
#include "../common.h"
#include "vitrail/recovery/ensemble.h"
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

void parseShiftMode(const std::string& mode, SparseRecoveryOptions& opt, const char* who) {
  opt.shiftMode = fromName(shiftModeFromName, mode, who);
}

void bindRecoverySparse(py::module_& m) {
  m.def("recover_sparse", [](py::object Y, py::object L, const BandGeometry& g, const Dictionary& dict,
                             py::object mu, int shift, const std::string& shiftMode, bool coupled, double muScale,
                             int threads, double tolerance, bool warmStart, bool workingSet, bool prune, double pruneSignificance,
                             double pruneMaxRssIncrease, int maxTerms, py::object weightBits, py::object saturation,
                             py::object ensembleArg, double ensembleFraction, std::uint64_t ensembleSeed, bool ensembleCalibrateMass,
                             py::object progress) {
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
        opt.workingSet = workingSet;
        opt.prune = prune;
        opt.pruning.significance = pruneSignificance;
        opt.pruning.maxRssIncrease = pruneMaxRssIncrease;
        opt.pruning.maxTerms = maxTerms;
        opt.pruning.weightBits = parseWeightBits(weightBits, "recover_sparse");
        opt.saturation = parseSaturation(saturation, "recover_sparse");
        PyProgress cb(progress);
        opt.progress = cb.get();
        const bool automatic = py::isinstance<py::str>(ensembleArg) && ensembleArg.cast<std::string>() == "auto";
        if (!automatic && !(py::isinstance<py::int_>(ensembleArg) && !py::isinstance<py::bool_>(ensembleArg)))
          throw py::value_error("recover_sparse: ensemble must be 'auto' or a member count >= 0 (0: one recovery), got " +
                                py::repr(ensembleArg).cast<std::string>());
        const int ensemble = automatic ? autoEnsembleMembers(yv.count, dict.window() * dict.window())
                                       : ensembleArg.cast<int>();
        if (ensemble < 0) throw py::value_error("recover_sparse: ensemble must be >= 0 (0: one recovery), got " + std::to_string(ensemble));
        if (ensemble == 0) return runWithProgress(cb, [&] { return recoverSparse(yv, lv, g, dict, opt); });
        EnsembleOptions eo;
        eo.members = ensemble;
        eo.fraction = ensembleFraction;
        eo.seed = ensembleSeed;
        eo.calibrateMass = ensembleCalibrateMass;
        Ltm out = runWithProgress(cb, [&] { return recoverSparseEnsemble(yv, lv, g, dict, opt, eo); });
        if (automatic) out.metadata()["ensemble_rule"] = std::string("auto: 3 P < nu");
        return out;
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::arg("dictionary"), py::arg("mu") = "auto",
      py::arg("shift") = SparseRecoveryOptions{}.shift, py::kw_only(),
      py::arg("shift_mode") = shiftModeName(SparseRecoveryOptions{}.shiftMode),
      py::arg("coupled") = SparseRecoveryOptions{}.coupled, py::arg("mu_scale") = SparseRecoveryOptions{}.muScale,
      py::arg("threads") = SparseRecoveryOptions{}.threads, py::arg("tolerance") = SparseRecoveryOptions{}.tolerance,
      py::arg("warm_start") = SparseRecoveryOptions{}.warmStart,
      py::arg("working_set") = SparseRecoveryOptions{}.workingSet, py::arg("prune") = SparseRecoveryOptions{}.prune,
      py::arg("prune_significance") = CodePruningOptions{}.significance,
      py::arg("prune_max_rss_increase") = CodePruningOptions{}.maxRssIncrease,
      py::arg("max_terms") = CodePruningOptions{}.maxTerms, py::arg("weight_bits") = "auto",
      py::arg("saturation") = "auto", py::arg("ensemble") = "auto",
      py::arg("ensemble_fraction") = EnsembleOptions{}.fraction, py::arg("ensemble_seed") = EnsembleOptions{}.seed,
      py::arg("ensemble_calibrate_mass") = EnsembleOptions{}.calibrateMass,
      py::arg("progress") = py::none(),
      R"doc(Sparse recovery in a material dictionary, eqs. (10)-(12); returns a coded Ltm.

mu: 'auto' (uncapped fit; outlier masses above mu_scale x the 99th percentile capped), a number, an
(H_c, W_c, C) array, or 'unbounded'/None. shift: delta of eq. (11) (translations in
[-delta, delta]^2), combined by 'average' (the Appendix) or 'joint' (one solve over all
translated atoms); 'auto' takes joint when P > support^2 (the dictionary's), else the centre window only. coupled: eq. (12), three codes per output channel over the RGB window.
working_set (default on): each solve on the atoms the neighbouring codes use, checked against the
whole dictionary and re-solved with any violating atom (the same certified optimum, faster at large K).
prune (default on): compact codes, each row pruned by backward elimination on the same data and refit
(see prune_codes for prune_significance, prune_max_rss_increase, max_terms, weight_bits).
ensemble: N >= 1, the mean of N recoveries, each from a random ensemble_fraction of the frames (drawn
from ensemble_seed; recovery/ensemble.h); 0, one recovery; 'auto' (default), 16 members when
3 P < window^2 (few patterns), else one recovery. ensemble_calibrate_mass (default on): each row's
mass (its floodlight response) moved toward eq. (7)'s by a weight fit on the members' held-out frames
(metadata ensemble_mass_weight; recovery/ensemble.h).)doc");
}

}  // namespace vitrail::python
