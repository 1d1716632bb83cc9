// SPDX-License-Identifier: Apache-2.0
// Bindings of the Fig. 17 baselines (l1-l2 and block-sparse, both non-negative) and of the
// support-compactness measure that tells them from a compact recovery.
#include <optional>
#include <string>

#include "common.h"
#include "vitrail/metrics/compactness.h"
#include "vitrail/recovery/baselines.h"

namespace vitrail::python {

namespace {

LambdaRule lambdaRuleOf(const std::string& rule, const char* who) {
  if (rule == "relative") return LambdaRule::Relative;
  if (rule == "fixed") return LambdaRule::Fixed;
  throw py::value_error(std::string(who) + ": lambda_rule must be 'relative' or 'fixed', got '" + rule + "'");
}

py::dict compactnessDict(Compactness&& c, double threshold) {
  py::dict d;
  d["mean"] = c.mean;
  d["energy_weighted"] = c.energyWeighted;
  d["per_pixel"] = toArray(std::move(c.perPixel));
  d["rows"] = c.rows;
  d["empty_rows"] = c.emptyRows;
  d["threshold"] = threshold;
  return d;
}

}  // namespace

void bindBaselines(py::module_& m) {
  m.def("recover_l1l2", [](py::object Y, py::object L, const BandGeometry& g, double lambda, const std::string& rule,
                           int threads, double tolerance, bool warmStart, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_l1l2: Y"), la = asFloatArray(L, "recover_l1l2: L");
        ConstStackView yv = stackView(ya, "recover_l1l2: Y (observations)");
        ConstStackView lv = stackView(la, "recover_l1l2: L (illuminations)");
        L1L2RecoveryOptions opt;
        opt.lambda = lambda;
        opt.lambdaRule = lambdaRuleOf(rule, "recover_l1l2");
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.warmStart = warmStart;
        PyProgress cb(progress);
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverL1L2(yv, lv, g, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("lam") = 0.05,
      py::arg("lambda_rule") = "relative", py::arg("threads") = 0, py::arg("tolerance") = 1e-10,
      py::arg("warm_start") = true, py::arg("progress") = py::none(),
      R"doc(Fig. 17(b): per pixel min 1/2 ||y - tau L_n||^2 + lam ||tau||_1, tau >= 0 (banded Ltm).
lambda_rule 'relative': lam is a fraction of lambda_max = max(L_n y) (the penalty that zeroes the pixel);
'fixed': lam is absolute. sklearn's Lasso(positive=True) solves the same problem at alpha = lam / P.)doc");

  m.def("recover_block_sparse", [](py::object Y, py::object L, const BandGeometry& g, double lambda,
                                   const std::string& rule, int block, int threads, double tolerance,
                                   int maxIterations, bool warmStart, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_block_sparse: Y"), la = asFloatArray(L, "recover_block_sparse: L");
        ConstStackView yv = stackView(ya, "recover_block_sparse: Y (observations)");
        ConstStackView lv = stackView(la, "recover_block_sparse: L (illuminations)");
        BlockSparseRecoveryOptions opt;
        opt.lambda = lambda;
        opt.lambdaRule = lambdaRuleOf(rule, "recover_block_sparse");
        opt.block = block;
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.maxIterations = maxIterations;
        opt.warmStart = warmStart;
        PyProgress cb(progress);
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverBlockSparse(yv, lv, g, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("lam") = 0.05,
      py::arg("lambda_rule") = "relative", py::arg("block") = 3, py::arg("threads") = 0,
      py::arg("tolerance") = 1e-7, py::arg("max_iterations") = 20000, py::arg("warm_start") = true,
      py::arg("progress") = py::none(),
      R"doc(Fig. 17(c): the non-negative group lasso over block x block cells of each window,
min 1/2 ||y - tau L_n||^2 + lam sum_g sqrt(|g|) ||tau_g||_2, tau >= 0 (banded Ltm). lambda_rule as
recover_l1l2, with lambda_max = max_g ||[L_n y]_g^+|| / sqrt(|g|).)doc");

  m.def("compactness", [](const Ltm& ltm, std::optional<const Ltm*> truth, double threshold, int connectivity,
                          int threads) {
        if (connectivity != 4 && connectivity != 8)
          throw py::value_error("compactness: connectivity must be 4 or 8, got " + std::to_string(connectivity));
        CompactnessOptions opt;
        opt.threshold = threshold;
        opt.connectivity = connectivity == 4 ? Connectivity::Four : Connectivity::Eight;
        opt.threads = threads;
        Compactness c;
        {
          py::gil_scoped_release release;
          c = truth && *truth ? compactness(ltm, **truth, opt) : compactness(ltm, opt);
        }
        return compactnessDict(std::move(c), threshold);
      },
      py::arg("ltm"), py::arg("truth") = py::none(), py::kw_only(), py::arg("threshold") = 0.02,
      py::arg("connectivity") = 8, py::arg("threads") = 0,
      "Share of each row's energy outside its largest connected component (or outside the true support).");
}

}  // namespace vitrail::python
