// SPDX-License-Identifier: Apache-2.0
// Bindings of recovery/baselines.h: the Fig. 17 baselines, l1-l2 and block-sparse (both
// non-negative).
#include <string>

#include "../common.h"
#include "vitrail/recovery/baselines.h"

namespace vitrail::python {

namespace {

LambdaRule lambdaRuleOf(const std::string& rule, const char* who) { return fromName(lambdaRuleFromName, rule, who); }

}  // namespace

void bindRecoveryBaselines(py::module_& m) {
  m.def("recover_l1l2", [](py::object Y, py::object L, const BandGeometry& g, double lambda, const std::string& rule,
                           int threads, double tolerance, bool warmStart, py::object saturation, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_l1l2: Y"), la = asFloatArray(L, "recover_l1l2: L");
        ConstStackView yv = stackView(ya, "recover_l1l2: Y (observations)");
        ConstStackView lv = stackView(la, "recover_l1l2: L (illuminations)");
        L1L2RecoveryOptions opt;
        opt.lambda = lambda;
        opt.lambdaRule = lambdaRuleOf(rule, "recover_l1l2");
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.warmStart = warmStart;
        opt.saturation = parseSaturation(saturation, "recover_l1l2");
        PyProgress cb(progress);
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverL1L2(yv, lv, g, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("lam") = L1L2RecoveryOptions{}.lambda,
      py::arg("lambda_rule") = lambdaRuleName(L1L2RecoveryOptions{}.lambdaRule),
      py::arg("threads") = L1L2RecoveryOptions{}.threads, py::arg("tolerance") = L1L2RecoveryOptions{}.tolerance,
      py::arg("warm_start") = L1L2RecoveryOptions{}.warmStart, py::arg("saturation") = "auto",
      py::arg("progress") = py::none(),
      R"doc(Fig. 17(b): per pixel min 1/2 ||y - tau L_n||^2 + lam ||tau||_1, tau >= 0 (banded Ltm).
lambda_rule 'relative': lam is a fraction of lambda_max = max(L_n y) (the penalty that zeroes the pixel);
'fixed': lam is absolute. sklearn's Lasso(positive=True) solves the same problem at alpha = lam / P.)doc");

  m.def("recover_block_sparse", [](py::object Y, py::object L, const BandGeometry& g, double lambda,
                                   const std::string& rule, int block, int threads, double tolerance,
                                   int maxIterations, bool warmStart, py::object saturation, py::object progress) {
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
        opt.saturation = parseSaturation(saturation, "recover_block_sparse");
        PyProgress cb(progress);
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverBlockSparse(yv, lv, g, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("lam") = BlockSparseRecoveryOptions{}.lambda,
      py::arg("lambda_rule") = lambdaRuleName(BlockSparseRecoveryOptions{}.lambdaRule),
      py::arg("block") = BlockSparseRecoveryOptions{}.block, py::arg("threads") = BlockSparseRecoveryOptions{}.threads,
      py::arg("tolerance") = BlockSparseRecoveryOptions{}.tolerance,
      py::arg("max_iterations") = BlockSparseRecoveryOptions{}.maxIterations,
      py::arg("warm_start") = BlockSparseRecoveryOptions{}.warmStart, py::arg("saturation") = "auto",
      py::arg("progress") = py::none(),
      R"doc(Fig. 17(c): the non-negative group lasso over block x block cells of each window,
min 1/2 ||y - tau L_n||^2 + lam sum_g sqrt(|g|) ||tau_g||_2, tau >= 0 (banded Ltm). lambda_rule as
recover_l1l2, with lambda_max = max_g ||[L_n y]_g^+|| / sqrt(|g|).)doc");
}

}  // namespace vitrail::python
